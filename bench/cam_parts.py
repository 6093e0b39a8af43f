"""Where a trained encoder's CAM falls: its share of each scene part (the door handle, the door,
the hand, ...) on the validation demos, beside the share of the image the part covers.

For each checkpoint, every validation episode of the store is replayed in the simulator from its
demo file (``korol.viz.parts.store_episode_labels``: the replay must reproduce the store's
frames) to label each pixel with its part, and the CAM of the paper's Fig. 5
(``korol.viz.cam.episode_cams``) is split over the parts as export-cam's ``cam.json`` does
(``cam_part_shares``: upsampled to the image, each frame above its own minimum; ``--raw`` keeps
the minimum), frames averaged, episodes averaged; a second table gives the lift of the first
part, the hand and the second part in each third of the episode (the paper reads its figure as
the hand first, then the hand and the handle, the handle and the door last). ``lift`` is share / area: 1 for a map spread
evenly over the image. With ``--untrained`` each checkpoint's architecture is also scored at its
seed-0 initialisation (same input standardisation): what the architecture does before any
training. ``--out`` writes each model's strip (RGB, CAM overlay, part map) of the first
validation episode.

Run (door, paper-10 seed 0's store and demos, a checkpoint of korol-reference):
``.venv/bin/python bench/cam_parts.py --task door --demos ../wt0/data/demos/door
--store ../wt0/data/datasets/door.zarr --model r18-64=../wt0/models/door/korol-reference.pt
--untrained --out /tmp/cam-parts`` (about 20 s a model at 64 px, 2-core CPU)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from korol.data.dct import model_input
from korol.data.store import open_store
from korol.methods import agent_from_payload, read_model
from korol.models.encoder import ObjectEncoder
from korol.tasks import get_task
from korol.viz.cam import episode_cams, render_episode
from korol.viz.parts import PARTS, REST, cam_part_shares, store_episode_labels

# part colours of the strip's third row, in PARTS order (REST is black)
COLOURS = np.array([[230, 40, 40], [40, 90, 230], [40, 200, 60], [240, 220, 40], [150, 150, 150],
                    [200, 80, 200]], np.uint8)


def untrained_like(encoder: ObjectEncoder, seed: int = 0) -> ObjectEncoder:
    """The same architecture at a seeded initialisation, with the trained one's standardisation."""
    torch.manual_seed(seed)
    fresh = ObjectEncoder(**encoder.config)
    fresh.set_normalisation(encoder.input_mean, encoder.input_std)
    return fresh.eval()


def _mean(shares: list[dict], parts: list[str]) -> dict[str, dict[str, float]]:
    keys = shares[0][parts[0]].keys()
    return {p: {k: float(np.nanmean([e[p][k] for e in shares])) for k in keys} for p in parts}


def score(encoder, with_dct, store, labels, names, raw=False, phases=3):
    """The CAM's part shares (mean over the validation episodes), the same per consecutive
    ``phases`` of each episode's frames, and the first episode's CAMs."""
    whole, by_phase, first = [], [[] for _ in range(phases)], None
    for val_index, episode_labels in enumerate(labels):
        index = int(store.val_episodes[val_index])
        rgbd = store.episode(index, "rgbd")
        dct = store.episode(index, "dct") if with_dct else None
        goal = store.episode(index, "goal") if encoder.harmonic is not None else None
        cams, _ = episode_cams(encoder, model_input(rgbd, dct, with_dct=with_dct), goal)
        first = cams if first is None else first

        def shares(frames):
            return cam_part_shares(cams[frames], episode_labels[frames], names, above_min=not raw)

        whole.append(shares(slice(None)))
        bounds = np.linspace(0, len(cams), phases + 1).round().astype(int)
        for k in range(phases):
            by_phase[k].append(shares(slice(bounds[k], bounds[k + 1])))
    parts = [*names, REST]
    return _mean(whole, parts), [_mean(p, parts) for p in by_phase], first, tuple(cams.shape[1:])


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

    spec, names = get_task(args.task), list(PARTS[args.task])
    store = open_store(args.store, task=args.task)
    # every validation episode replayed from its demo file (frames checked against the store's)
    labels = [store_episode_labels(store, i, args.demos) for i in range(len(store.val_episodes))]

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
            shares, phases, cams, cam_size = score(enc, with_dct, store, labels, names, args.raw)
            rows.append((name, cam_size, shares, phases))
            if args.out:
                _write_strip(args.out / f"{name.replace(' ', '-')}.png", store, cams, labels[0])

    area = rows[0][2]
    header = "| model | CAM map | " + " | ".join(f"{p} % (lift)" for p in [*names, REST]) + f" | frames peaking on {names[0]} / hand |"
    print(header)
    print("|" + " --- |" * (header.count("|") - 1))
    print("| image area | - | " + " | ".join(f"{100 * area[p]['area_share']:.1f}" for p in [*names, REST]) + " | - |")
    first = names[0]
    for name, cam_size, shares, _ in rows:
        cells = [f"{100 * shares[p]['cam_share']:.1f} ({shares[p]['lift']:.2f})" for p in [*names, REST]]
        print(f"| {name} | {cam_size[0]}x{cam_size[1]} | " + " | ".join(cells)
              + f" | {100 * shares[first]['peak_frames']:.0f}% / {100 * shares['hand']['peak_frames']:.0f}% |")
    # the paper's reading of its figure: the hand first, then the hand and the handle, the handle and door last
    shown = [first, "hand", names[1]]
    print()
    print("| model | " + " | ".join(f"{p} lift, thirds of the episode" for p in shown) + " |")
    print("|" + " --- |" * (len(shown) + 1))
    for name, _, _, phases in rows:
        cells = [" / ".join(f"{ph[p]['lift']:.2f}" for ph in phases) for p in shown]
        print(f"| {name} | " + " | ".join(cells) + " |")


def _write_strip(path: Path, store, cams, labels, n_frames: int = 8) -> None:
    """The first validation episode: RGB, CAM overlay (as export-cam draws it), part map."""
    import imageio.v2 as imageio

    rgb = np.moveaxis(store.episode(int(store.val_episodes[0]), "rgbd")[:, :3], 1, -1)
    frames = np.linspace(0, len(rgb) - 1, n_frames).round().astype(int)
    scale = 4  # export-cam's display scale
    strip, _, _ = render_episode(rgb, cams, frames, display_scale=scale)
    lut = np.vstack([COLOURS[:int(labels.max())], np.zeros((1, 3), np.uint8)])  # labels.max() is REST
    parts = np.concatenate([lut[labels[t]] for t in frames], axis=1)
    parts = parts.repeat(scale, 0).repeat(scale, 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.imwrite(path, np.concatenate([strip, parts], axis=0))


if __name__ == "__main__":
    main()
