"""Where a trained encoder's CAM falls: its share of each scene part (the door handle, the door,
the hand, ...) on the validation demos, beside the share of the image the part covers.

For each checkpoint, every validation episode of the store is replayed in the simulator from its
demo file (``korol.viz.parts.replay_labels``: the replay must reproduce the recorded robot
states and frames) to label each pixel with its part; the CAM of the paper's Fig. 5
(``korol.viz.cam.episode_cams``, bilinearly upsampled to the image as export-cam draws it) is
then split over the parts (``part_shares``), frames averaged, episodes averaged. Each frame's map
is taken above its own minimum, as the classic CAM is normalised for display (Zhou et al.: ``cam -
min``, then over its max), so that an activation the whole frame shares does not count for every
part (``--raw`` keeps it). ``lift`` is share / area: 1 for a map spread evenly over the image. With ``--untrained`` each checkpoint's
architecture is also scored at its seed-0 initialisation (same input standardisation), which
says what the architecture does before any training. ``--out`` writes each model's strip (RGB,
CAM overlay, part map) of the first validation episode.

Run (door, paper-10 seed 0's store and demos, a checkpoint of korol-reference):
``.venv/bin/python bench/cam_parts.py --task door --demos ../wt0/data/demos/door
--store ../wt0/data/datasets/door.zarr --model r18-64=../wt0/models/door/korol-reference.pt
--untrained --out /tmp/cam-parts``
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import torch

from korol.data.dct import model_input
from korol.data.episodes import episode_path, read_episode
from korol.data.store import open_store
from korol.methods import agent_from_payload, read_model
from korol.models.encoder import ObjectEncoder
from korol.tasks import get_task
from korol.viz.cam import episode_cams, render_episode, upsample
from korol.viz.parts import PARTS, REST, part_shares, replay_labels

# part colours of the strip's third row, in PARTS order (REST is black)
COLOURS = np.array([[230, 40, 40], [40, 90, 230], [40, 200, 60], [240, 220, 40], [150, 150, 150],
                    [200, 80, 200]], np.uint8)


def untrained_like(encoder: ObjectEncoder, seed: int = 0) -> ObjectEncoder:
    """The same architecture at a seeded initialisation, with the trained one's standardisation."""
    torch.manual_seed(seed)
    fresh = ObjectEncoder(**encoder.config)
    fresh.set_normalisation(encoder.input_mean, encoder.input_std)
    return fresh.eval()


def score(encoder, with_dct, store, episodes, labels, names, raw=False):
    """Mean over the episodes of part_shares, and the first episode's CAMs."""
    per_episode, first = [], None
    for index, episode in zip(store.val_episodes, episodes):
        rgbd = store.episode(int(index), "rgbd")
        dct = store.episode(int(index), "dct") if with_dct else None
        goal = store.episode(int(index), "goal") if encoder.harmonic is not None else None
        cams, _ = episode_cams(encoder, model_input(rgbd, dct, with_dct=with_dct), goal)
        first = cams if first is None else first
        heat = np.clip(upsample(cams, rgbd.shape[-1]), 0, None)
        if not raw:
            heat = heat - heat.min(axis=(1, 2), keepdims=True)
        per_episode.append(part_shares(heat, labels[episode.seed], names))
    keys = per_episode[0][names[0]].keys()
    mean = {p: {k: float(np.mean([e[p][k] for e in per_episode])) for k in keys} for p in [*names, REST]}
    return mean, first, tuple(cams.shape[1:])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="door")
    ap.add_argument("--demos", type=Path, required=True, help="the store's demo folder (episode files)")
    ap.add_argument("--store", type=Path, required=True)
    ap.add_argument("--model", action="append", required=True,
                    help="LABEL=CHECKPOINT[:VARIANT] (variant default korol-reference); repeatable")
    ap.add_argument("--untrained", action="store_true", help="also score each architecture untrained")
    ap.add_argument("--raw", action="store_true", help="score the maps as they are, not above each frame's minimum")
    ap.add_argument("--out", type=Path, help="folder for each model's strip (first validation episode)")
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    torch.set_grad_enabled(True)

    spec, names = get_task(args.task), list(PARTS[args.task])
    store = open_store(args.store, task=args.task)
    episodes = [read_episode(episode_path(args.demos, int(store.episode_seeds[i]))) for i in store.val_episodes]
    env = get_task(args.task).make_env(store.episode(int(store.val_episodes[0]), "rgbd").shape[-1],
                                       distribution=episodes[0].env.get("distribution", "env"))
    labels = {}
    for episode in episodes:
        lab, rgb = replay_labels(env, episode, PARTS[args.task])
        if not np.array_equal(rgb, episode.rgb):
            raise SystemExit(f"episode {episode.seed}: the replay's frames differ from the recorded ones")
        labels[episode.seed] = lab
    env.close()

    rows = []
    for item in args.model:
        label, _, rest = item.partition("=")
        path, _, variant = rest.partition(":")
        agent = agent_from_payload(read_model(path, variant or "korol-reference", args.task), spec)
        encoder, with_dct = agent.feature_encoder()
        candidates = [(label, encoder.eval())]
        if args.untrained:
            candidates.append((f"{label} untrained", untrained_like(encoder)))
        for name, enc in candidates:
            shares, cams, cam_size = score(enc, with_dct, store, episodes, labels, names, args.raw)
            rows.append((name, cam_size, shares))
            if args.out:
                _write_strip(args.out / f"{name.replace(' ', '-')}.png", store, episodes[0], cams,
                             labels[episodes[0].seed])

    area = rows[0][2]
    header = "| model | CAM map | " + " | ".join(f"{p} % (lift)" for p in [*names, REST]) + f" | frames peaking on {names[0]} / hand |"
    print(header)
    print("|" + " --- |" * (header.count("|") - 1))
    print("| image area | - | " + " | ".join(f"{100 * area[p]['area_share']:.1f}" for p in [*names, REST]) + " | - |")
    first = names[0]
    for name, cam_size, shares in rows:
        cells = [f"{100 * shares[p]['cam_share']:.1f} ({shares[p]['lift']:.2f})" for p in [*names, REST]]
        print(f"| {name} | {cam_size[0]}x{cam_size[1]} | " + " | ".join(cells)
              + f" | {100 * shares[first]['peak_frames']:.0f}% / {100 * shares['hand']['peak_frames']:.0f}% |")


def _write_strip(path: Path, store, episode, cams, labels, n_frames: int = 8) -> None:
    import imageio.v2 as imageio

    rgb = episode.rgb
    frames = np.linspace(0, len(rgb) - 1, n_frames).round().astype(int)
    strip, _, _ = render_episode(rgb, cams, frames)
    scale = strip.shape[0] // 2 // rgb.shape[1]
    lut = np.vstack([COLOURS[:int(labels.max())], np.zeros((1, 3), np.uint8)])  # labels.max() is REST
    parts = np.concatenate([lut[labels[t]] for t in frames], axis=1)
    parts = parts.repeat(scale, 0).repeat(scale, 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.imwrite(path, np.concatenate([strip, parts], axis=0))


if __name__ == "__main__":
    main()
