"""What a CAM lights: the scene part under each pixel of a demo's frames, and the CAM's share of
each part.

The paper's CAM figure (Fig. 5 and the appendix) is read by eye: the learned features "focus on
the object", the door handle and the hand. This module puts a number on it. A demo episode is
replayed in the simulator from its recorded initial state and actions (``replay_labels``; the
robot states must come out as recorded, so the replay is the episode), and at every frame the
renderer's segmentation pass says which geom each pixel shows; ``PARTS`` groups the geoms into
the task's parts by the body they belong to (a geom takes the part of its nearest listed
ancestor body, so the door's latch is the handle, not the door). ``part_shares`` then gives, per
part, the share of the CAM's mass on it, the share of the image it covers, and their ratio (the
lift: 1 is what a map spread evenly over the image gets; above 1 the map prefers the part).
``cam_part_shares`` scores combined CAMs as export-cam draws them: upsampled to the image, each
frame taken above its own minimum, as the classic CAM is normalised for display (Zhou et al.:
``cam - min``, then over the max), so that what the whole frame shares counts for no part.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from korol.data.episodes import Episode, episode_path, read_episode
from korol.data.store import Store
from korol.errors import KorolError

__all__ = ["PARTS", "REST", "cam_part_shares", "geom_parts", "part_shares", "replay_labels", "store_episode_labels"]

# the parts of each task's scene, by the bodies whose subtrees they are; anything else is REST
_HAND = ("forearm",)  # the arm's and the hand's bodies all lie under the forearm
PARTS: dict[str, dict[str, tuple[str, ...]]] = {
    "door": {"handle": ("latch",), "door": ("door",), "frame": ("frame",), "hand": _HAND, "table": ("table",)},
    "tool": {"hammer": ("Object",), "nail": ("nail",), "board": ("nail_board",), "hand": _HAND, "table": ("table",)},
    "relocation": {"ball": ("Object",), "hand": _HAND, "table": ("table",)},
    "reorientation": {"pen": ("Object",), "target": ("target",), "hand": _HAND, "table": ("table",)},
}
REST = "rest"  # the ground, the background and any geom of no listed body


def geom_parts(model: Any, parts: Mapping[str, Sequence[str]]) -> np.ndarray:
    """Return each geom's part index (ngeom,) int: the position in ``parts`` of the part of its
    nearest listed ancestor body (itself included), ``len(parts)`` (REST) where none is listed."""
    import mujoco

    body_part: dict[int, int] = {}
    for index, bodies in enumerate(parts.values()):
        for name in bodies:
            body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
            if body < 0:
                raise KorolError(f"part {list(parts)[index]!r}: body {name!r} is not in the model")
            body_part[body] = index
    labels = np.full(model.ngeom, len(parts), np.int64)
    for geom in range(model.ngeom):
        body = int(model.geom_bodyid[geom])
        while body not in body_part and body != 0:
            body = int(model.body_parentid[body])
        labels[geom] = body_part.get(body, len(parts))
    return labels


def replay_labels(env: Any, episode: Episode, parts: Mapping[str, Sequence[str]],
                  atol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Replay ``episode`` in ``env`` (a task env at the episode's image size) and return
    ``(labels, rgb)``: the part index of every pixel of every frame (T+1, H, W) int8 and the
    replay's own RGB frames (T+1, H, W, 3), for a check against the recorded ones.

    The env starts from the episode's recorded initial state and takes its recorded actions; a
    robot state that leaves the recorded one by more than ``atol`` stops the replay with an error
    (the labels would belong to another motion).
    """
    size = episode.rgb.shape[1]
    if env.image_size != size:
        raise KorolError(f"replay: the env renders {env.image_size} px, the episode's frames are {size} px")
    lookup = geom_parts(env.model, parts)
    env.set_state(episode.initial_state)
    labels, rgb = [], []
    for t in range(episode.horizon + 1):
        drift = float(np.abs(env.robot_state() - episode.robot_state[t]).max())
        if drift > atol:
            raise KorolError(f"replay of episode {episode.seed} left its recorded robot state at frame {t} "
                             f"(by {drift:.3g}); was it made with another simulator version?")
        ids = env.segment()
        labels.append(np.where(ids >= 0, lookup[np.clip(ids, 0, None)], len(parts)).astype(np.int8))
        rgb.append(env.render()[0])
        if t < episode.horizon:
            env.step(episode.action[t])
    return np.stack(labels), np.stack(rgb)


def part_shares(heat: np.ndarray, labels: np.ndarray, names: Sequence[str]) -> dict[str, dict[str, float]]:
    """Return, per part (``names`` and REST), the CAM's mean share on it over the frames, the
    mean share of the pixels it covers, their ratio (``lift``) and the fraction of frames whose
    CAM peaks on it.

    ``heat`` (T, H, W) >= 0 is the CAM at image resolution, ``labels`` (T, H, W) the part index
    of each pixel (``replay_labels``). Frames whose CAM is zero everywhere are left out.
    """
    heat = np.asarray(heat, np.float64)
    if heat.shape != labels.shape:
        raise KorolError(f"part_shares: CAM {heat.shape} and labels {labels.shape} differ in shape")
    if (heat < 0).any():
        raise KorolError("part_shares: the CAM must be >= 0 (combine_cams clips it)")
    names = [*names, REST]
    frames = heat.reshape(len(heat), -1).sum(axis=1) > 0
    heat, labels = heat[frames], labels[frames]
    if not len(heat):
        raise KorolError("part_shares: the CAM is zero on every frame")
    flat_heat, flat_labels = heat.reshape(len(heat), -1), labels.reshape(len(labels), -1)
    peaks = flat_labels[np.arange(len(heat)), flat_heat.argmax(axis=1)]
    total = flat_heat.sum(axis=1)
    out = {}
    for index, name in enumerate(names):
        on = flat_labels == index
        share = float(((flat_heat * on).sum(axis=1) / total).mean())
        area = float(on.mean())
        out[name] = {"cam_share": share, "area_share": area,
                     "lift": share / area if area > 0 else float("nan"),
                     "peak_frames": float((peaks == index).mean())}
    return out


def upsample(maps: Any, size: int) -> np.ndarray:
    """Return maps (B, h, w) (an array or tensor) bilinearly resized to (B, size, size) as float64."""
    import torch
    import torch.nn.functional as F

    t = torch.as_tensor(np.asarray(maps, np.float64))[:, None]
    return F.interpolate(t, size=(size, size), mode="bilinear", align_corners=False)[:, 0].numpy()


def validation_episode(store: Store, val_index: int) -> int:
    """Return the store index of validation episode ``val_index`` (``export_cam.episode``)."""
    n_val = len(store.val_episodes)
    if not 0 <= val_index < n_val:
        raise KorolError(f"export_cam.episode={val_index} is out of range: {store.path} has {n_val} "
                         f"validation episodes (0..{n_val - 1})")
    return int(store.val_episodes[val_index])


def cam_part_shares(cams: np.ndarray, labels: np.ndarray, names: Sequence[str],
                    above_min: bool = True) -> dict[str, dict[str, float]]:
    """``part_shares`` of combined CAMs (T, h, w) >= 0, upsampled bilinearly to the labels' (T, H, W)
    and taken above each frame's minimum (see the module docstring; ``above_min=False`` scores
    the maps as they are). A frame whose map is flat (a 1x1 map: an image of 32 px or less
    through ResNet-18) then counts as spread evenly: lift 1."""
    heat = np.clip(upsample(cams, labels.shape[-1]), 0.0, None)
    if above_min:
        heat = heat - heat.min(axis=(1, 2), keepdims=True)
        heat[heat.reshape(len(heat), -1).max(axis=1) <= 0] = 1.0
    return part_shares(heat, labels, names)


def store_episode_labels(store: Any, val_index: int, demos: Path) -> np.ndarray:
    """Return the part labels (T+1, H, W) of the store's validation episode ``val_index``, by
    replaying its demo file in ``demos``; a ``KorolError`` says why where that cannot be done
    (no parts for the task, no such file, a demo without a full initial state, a replay that
    does not reproduce the store's frames)."""
    from korol.tasks import get_task

    if store.task not in PARTS:
        raise KorolError(f"no scene parts are listed for {store.task} (korol.viz.parts.PARTS)")
    index = validation_episode(store, val_index)
    path = episode_path(demos, int(store.episode_seeds[index]))
    if not path.is_file():
        raise KorolError(f"{path} not found (the store's demos are not in {demos})")
    episode = read_episode(path)
    rgb = np.moveaxis(store.episode(index, "rgbd")[:, :3], 1, -1)
    if not np.array_equal(episode.rgb, rgb):
        raise KorolError(f"{path}: its frames are not the store's episode {index}")
    env = get_task(store.task).make_env(rgb.shape[1], distribution=episode.env.get("distribution", "env"))
    try:
        labels, replayed = replay_labels(env, episode, PARTS[store.task])
    except ValueError as exc:  # set_state: a demo without a full recorded state (imported)
        raise KorolError(f"{path}: cannot replay it ({exc})") from None
    finally:
        env.close()
    if not np.array_equal(replayed, rgb):
        raise KorolError(f"{path}: the replay's frames differ from the recorded ones")
    return labels
