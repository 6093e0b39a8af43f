"""Class activation maps (CAM, Zhou et al. 2016) of KOROL's object features over an episode.

The encoder's head is not linear (pooled 512 [+ goal embedding] -> 128 -> ReLU -> m), so the
classic CAM, whose weights are the one linear layer after global average pooling, does not apply
as it is. We use the head's exact local linearisation instead: global average pooling is linear,
so with ``J = d feature / d pooled`` (m, C) at the frame's own pooled vector (the goal held fixed),

    CAM_j(y, x) = sum_k J_jk A_k(y, x),        A = encoder.feature_map(image)  (C, h, w)

whose spatial mean is ``J_j . pooled``: the part of feature j that the head, linearised where the
frame puts it, reads from the image. Where the head is one linear layer (or its ReLU is active
everywhere) J is that layer's weight matrix and this is the classic CAM; in general it equals
Grad-CAM with spatially averaged gradients (``J / (h w)`` is the gradient at every cell).

Combining the m features: the sign of a learned object feature is arbitrary (K absorbs it), so a
signed sum would let features cancel. We sum the per-feature maps clipped at 0,
``sum_j relu(CAM_j)``: where anything in the image drives some feature up. The map is upsampled
bilinearly to the image, and normalised by one scale per strip (the maximum over all frames of the
episode), so its intensity is comparable across time; the scale is reported in ``cam.json``.

A keypoint encoder (``pool = keypoints``) reads positions, not a pooled map, so the head's
Jacobian is per keypoint coordinate instead: with ``J = d feature / d keypoints`` (m, K, 2 or 3)
and ``S_k`` the k-th keypoint's softmax map,

    CAM_j(y, x) = sum_k |J_jk| S_k(y, x),

each keypoint's attention weighted by how much feature j moves with it (a position has no sign
to clip, so the magnitude counts); its spatial sum is ``sum_k |J_jk|``. The strip of such an
encoder also marks each keypoint where it is, on the overlay row: a white disc with a black rim,
its radius growing with the keypoint's weight ``sum_j |J_jk|`` (its share of the frame's total),
and ``cam.json`` records every strip frame's keypoints (``keypoints``: x, y in pixels and weight).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from korol.atomic import atomic_dir
from korol.data.dct import model_input
from korol.data.store import Store
from korol.errors import KorolError
from korol.models.encoder import ObjectEncoder
from korol.viz.parts import PARTS, cam_part_shares, upsample, validation_episode

__all__ = [
    "centroid", "combine_cams", "draw_keypoints", "episode_cams", "episode_keypoints", "export_episode_cam",
    "head_jacobian", "linearised_cam", "overlay", "render_episode", "strip_image", "upsample", "validation_episode",
]


def head_jacobian(encoder: ObjectEncoder, pooled: torch.Tensor,
                  goal: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Return ``(J, feature)``: d feature / d pooled (B, m, C) and the feature (B, m).

    ``pooled`` (B, C) is what the head reads (``ObjectEncoder.pool``); the goal (B, g), for encoders built
    with one, enters the head as in ``ObjectEncoder.forward`` and is held fixed.
    """
    pooled = pooled.detach().requires_grad_(True)
    with torch.enable_grad():
        head_in = pooled
        if encoder.harmonic is not None:
            if goal is None:
                raise KorolError("this encoder was built for a task with a goal: pass the goal")
            head_in = torch.cat([pooled, encoder.harmonic(goal)], dim=-1)
        feature = encoder.head(head_in)  # (B, m)
        # samples are independent in the head, so the gradient of a batch sum is per sample
        rows = [torch.autograd.grad(feature[:, j].sum(), pooled, retain_graph=True)[0]
                for j in range(feature.shape[1])]
    return torch.stack(rows, dim=1), feature.detach()  # (B, m, C), (B, m)


def linearised_cam(encoder: ObjectEncoder, image: torch.Tensor,
                   goal: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Return ``(cams, feature)``: the per-feature maps CAM_j (B, m, h, w) and the feature (B, m).

    ``image`` (B, C_in, H, W) is the encoder's input (``model_input``); see the module docstring.
    """
    with torch.no_grad():
        fmap = encoder.feature_map(image)  # (B, C, h, w)
        pooled = encoder.pool(fmap, image)  # (B, C) | (B, K * 2 or 3)
    J, feature = head_jacobian(encoder, pooled, goal)
    if encoder.keypoints is None:
        return torch.einsum("bjc,bchw->bjhw", J, fmap), feature
    with torch.no_grad():
        attention = encoder.keypoints.attention(fmap)  # (B, K, h, w)
    b, m, _ = J.shape
    weight = J.reshape(b, m, attention.shape[1], -1).abs().sum(-1)  # (B, m, K)
    return torch.einsum("bjk,bkhw->bjhw", weight, attention), feature


def combine_cams(cams: torch.Tensor) -> torch.Tensor:
    """Return ``sum_j relu(CAM_j)`` (B, h, w) of per-feature maps (B, m, h, w)."""
    return cams.clamp(min=0).sum(dim=1)


def _batches(encoder: ObjectEncoder, images: np.ndarray, goal: np.ndarray | None, batch: int):
    """Yield ``(images, goal)`` batches as tensors on the encoder's device (eval mode)."""
    encoder.eval()
    device = next(encoder.parameters()).device
    for start in range(0, len(images), batch):
        x = torch.from_numpy(images[start:start + batch]).to(device)
        yield x, torch.from_numpy(goal[start:start + batch]).to(device) if goal is not None else None


@torch.no_grad()
def episode_cams(encoder: ObjectEncoder, images: np.ndarray, goal: np.ndarray | None = None,
                 batch: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Return the combined CAMs (T, h, w) and the features (T, m) of an episode's frames.

    ``images`` (T, C_in, H, W) float32 from ``model_input``; ``goal`` (T, g), or None without one.
    """
    cams, features = [], []
    for x, g in _batches(encoder, images, goal, batch):
        per_feature, feature = linearised_cam(encoder, x, g)
        cams.append(combine_cams(per_feature).double().cpu().numpy())
        features.append(feature.double().cpu().numpy())
    return np.concatenate(cams), np.concatenate(features)


@torch.no_grad()
def episode_keypoints(encoder: ObjectEncoder, images: np.ndarray, goal: np.ndarray | None = None,
                      batch: int = 64) -> tuple[np.ndarray, np.ndarray] | None:
    """Return a keypoint encoder's keypoints (T, K, 2), x and y on [-1, 1] (the image's edges),
    and each one's weight (T, K) ``sum_j |d feature_j / d keypoint_k|``; None for another encoder."""
    if encoder.keypoints is None:
        return None
    points, weights = [], []
    for x, g in _batches(encoder, images, goal, batch):
        pooled = encoder.pool(encoder.feature_map(x), x)  # (B, K * 2 or 3)
        J, _ = head_jacobian(encoder, pooled, g)  # (B, m, K * 2 or 3)
        k = encoder.keypoints.proj.out_channels
        points.append(pooled.reshape(len(x), k, -1)[..., :2].double().cpu().numpy())
        weights.append(J.reshape(len(x), J.shape[1], k, -1).abs().sum(dim=(1, 3)).double().cpu().numpy())
    return np.concatenate(points), np.concatenate(weights)


def draw_keypoints(image: np.ndarray, points: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Return ``image`` (S, S, 3) uint8 with keypoints (K, 2) on [-1, 1] drawn as white discs with
    a black rim, radius S/128 to S/40 by each one's share of ``weights`` (K,)."""
    import cv2

    out = np.ascontiguousarray(image.copy())
    size = image.shape[0]
    share = weights / weights.sum() if weights.sum() > 0 else np.full(len(weights), 1.0 / len(weights))
    for (x, y), w in sorted(zip(points, share), key=lambda item: item[1]):  # the heaviest on top
        centre = (int(round((x + 1) / 2 * size - 0.5)), int(round((y + 1) / 2 * size - 0.5)))
        radius = int(round(size / 128 + (size / 40 - size / 128) * min(1.0, w * len(share) / 4)))
        cv2.circle(out, centre, radius + 1, (0, 0, 0), -1, lineType=cv2.LINE_AA)
        cv2.circle(out, centre, radius, (255, 255, 255), -1, lineType=cv2.LINE_AA)
    return out


def centroid(heat: np.ndarray) -> list[float] | None:
    """Return the activation-weighted centre ``[x, y]`` in pixels (origin top left, pixel centres
    at integers) of a map (H, W) >= 0, or None where it is zero everywhere."""
    total = float(heat.sum())
    if total <= 0:
        return None
    ys, xs = np.mgrid[0:heat.shape[0], 0:heat.shape[1]]
    return [float((heat * xs).sum() / total), float((heat * ys).sum() / total)]


def overlay(rgb: np.ndarray, heat: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """Return rgb (H, W, 3) uint8, enlarged (nearest) to heat's (S, S), blended with heat in
    [0, 1] coloured by the JET colormap (blue low, red high): (S, S, 3) uint8."""
    import cv2

    size = heat.shape[0]
    big = cv2.resize(rgb, (size, size), interpolation=cv2.INTER_NEAREST).astype(np.float64)
    levels = np.round(np.clip(heat, 0.0, 1.0) * 255).astype(np.uint8)
    colour = cv2.applyColorMap(levels, cv2.COLORMAP_JET)[..., ::-1].astype(np.float64)  # BGR -> RGB
    return np.round((1.0 - alpha) * big + alpha * colour).astype(np.uint8)


def strip_image(rgbs: list[np.ndarray], overlays: list[np.ndarray]) -> np.ndarray:
    """Return frames left to right, RGB on top and its overlay below: (2 S, n S, 3) uint8."""
    import cv2

    size = overlays[0].shape[0]
    top = [cv2.resize(rgb, (size, size), interpolation=cv2.INTER_NEAREST) for rgb in rgbs]
    return np.concatenate([np.concatenate(top, axis=1), np.concatenate(overlays, axis=1)], axis=0)


def episode_overlays(rgb: np.ndarray, cams: np.ndarray, display_scale: int = 4,
                     alpha: float = 0.5) -> list[np.ndarray]:
    """Return every frame's overlay (S, S, 3), S = H * ``display_scale``, all on one colour
    scale: the episode's maximum."""
    scale = float(cams.max())
    heat = upsample(cams, rgb.shape[1] * display_scale) / (scale if scale > 0 else 1.0)
    return [overlay(rgb[t], heat[t], alpha) for t in range(len(rgb))]


def render_episode(rgb: np.ndarray, cams: np.ndarray, strip_frames: np.ndarray,
                   display_scale: int = 4, alpha: float = 0.5) -> tuple[np.ndarray, list[np.ndarray], dict[str, Any]]:
    """Return ``(strip, gif_frames, stats)`` of an episode.

    ``rgb`` (T, H, W, 3) uint8, ``cams`` (T, h, w) the combined maps, ``strip_frames`` the frame
    indices of the strip. Every overlay uses one scale, the episode's maximum; ``stats`` holds it
    and, per frame, the map's max and mean at image resolution (before scaling) and its centroid.
    """
    scale = float(cams.max())
    heat_image = upsample(cams, rgb.shape[1])  # (T, H, W), for the numbers
    overlays = episode_overlays(rgb, cams, display_scale, alpha)
    strip = strip_image([rgb[t] for t in strip_frames], [overlays[t] for t in strip_frames])
    per_frame = [{"frame": t, "max": float(heat_image[t].max()), "mean": float(heat_image[t].mean()),
                  "centroid_px": centroid(heat_image[t])} for t in range(len(rgb))]
    return strip, overlays, {"scale": scale, "per_frame": per_frame}


CAM_FILES = ("strip.png", "episode.gif", "cam.json")


def is_cam_folder(folder: Path) -> bool:
    """Return whether ``folder`` holds only what ``export_episode_cam`` writes (what it may replace)."""
    return all(p.name in CAM_FILES and p.is_file() for p in folder.iterdir())


def _write(folder: Path, strip: np.ndarray, gif_frames: list[np.ndarray], summary: dict[str, Any]) -> None:
    """Write strip.png, episode.gif and cam.json into ``folder``."""
    import imageio.v2 as imageio

    imageio.imwrite(folder / "strip.png", strip)
    # duration in ms (imageio >= 2.28 writes GIFs with its pillow plugin): 20 frames/s
    imageio.mimsave(folder / "episode.gif", gif_frames, duration=50, loop=0)
    (folder / "cam.json").write_text(json.dumps(summary, indent=1))


def export_episode_cam(store: Store, encoder: ObjectEncoder, with_dct: bool, val_index: int,
                       n_frames: int, out: Path, display_scale: int = 4,
                       labels: np.ndarray | str | None = None) -> dict[str, Any]:
    """Write the CAMs of validation episode ``val_index`` to ``out`` and return the summary.

    ``out`` gets ``strip.png`` (``n_frames`` frames evenly spaced over the episode; RGB above,
    overlay below, each frame enlarged ``display_scale`` times), ``episode.gif`` (every frame's
    overlay) and ``cam.json`` (the summary). The goal, for tasks with one, is the stored one.
    ``labels``, the episode's scene parts per pixel (``korol.viz.parts.store_episode_labels``),
    adds the CAM's share of each part (``cam_part_shares``) as ``parts``; a string instead says
    why there are none (kept as ``parts_note``).
    """
    # a foreign out is refused before the work; a failure leaves the old output as it was
    with atomic_dir(Path(out), is_cam_folder, "CAM export folder") as tmp:
        return _export(store, encoder, with_dct, val_index, n_frames, tmp, display_scale, labels)


def _export(store: Store, encoder: ObjectEncoder, with_dct: bool, val_index: int, n_frames: int,
            folder: Path, display_scale: int, labels: np.ndarray | str | None = None) -> dict[str, Any]:
    episode = validation_episode(store, val_index)
    rgbd = store.episode(episode, "rgbd")  # (T, 4, H, W) uint8
    if rgbd.shape[-1] != encoder.config["image_size"]:
        raise KorolError(f"{store.path}: {rgbd.shape[-1]} px frames, but the model was trained on "
                         f"{encoder.config['image_size']} px; retrain it on this store")
    if n_frames > len(rgbd):
        raise KorolError(f"export_cam.frames={n_frames} exceeds the {len(rgbd)} frames of episode {episode}")
    dct = store.episode(episode, "dct") if with_dct else None
    goal = store.episode(episode, "goal") if encoder.harmonic is not None else None
    images = model_input(rgbd, dct, with_dct=with_dct)
    cams, _ = episode_cams(encoder, images, goal)
    strip_frames = np.linspace(0, len(rgbd) - 1, n_frames).round().astype(int)
    rgb = np.moveaxis(rgbd[:, :3], 1, -1)  # (T, H, W, 3)
    strip, gif_frames, stats = render_episode(rgb, cams, strip_frames, display_scale)
    tracks = episode_keypoints(encoder, images, goal)
    if tracks is not None:  # mark the keypoints on the strip's overlay row and on every GIF frame
        points, weights = tracks
        size = gif_frames[0].shape[0]
        gif_frames = [draw_keypoints(f, points[t], weights[t]) for t, f in enumerate(gif_frames)]
        strip[size:] = np.concatenate([gif_frames[t] for t in strip_frames], axis=1)
        pixel = rgbd.shape[-1] / 2
        stats["keypoints"] = [{"frame": int(t), "x_px": ((points[t, :, 0] + 1) * pixel - 0.5).round(2).tolist(),
                               "y_px": ((points[t, :, 1] + 1) * pixel - 0.5).round(2).tolist(),
                               "weight": weights[t].round(6).tolist()} for t in strip_frames]
    summary = {
        "task": store.task, "episode": episode, "validation_index": val_index,
        "seed": int(store.episode_seeds[episode]), "episode_frames": len(rgbd),
        "strip_frames": strip_frames.tolist(), "image_size": int(rgbd.shape[-1]),
        "display_scale": display_scale, "cam_size": list(cams.shape[1:]),
        "combine": "sum_j relu(CAM_j), CAM_j = sum_k (d o_j / d pooled_k) A_k; one scale per strip",
        **stats,
    }
    if isinstance(labels, np.ndarray):
        summary["parts"] = cam_part_shares(cams, labels, list(PARTS[store.task]))
    else:
        summary["parts"], summary["parts_note"] = None, labels or "no scene labels given"
    _write(folder, strip, gif_frames, summary)
    return summary


def export_variant_cams(task: str, store: Store, variants: Sequence[tuple[str, Any, dict]], cfg: Any, folder: Path,
                        demos: Path, device: Any, track: bool = True) -> None:
    """What ``korol-stage export-cam`` writes into ``folder``: each variant's CAMs of validation
    episode ``cfg.episode`` (``<variant>/strip.png``, ``episode.gif``, ``cam.json`` with the CAM's
    share of each scene part when the demo in ``demos`` can be replayed; else it says why), a line
    per variant, each logged to the tracker."""
    from korol.tracking import make_tracker
    from korol.viz.parts import store_episode_labels

    labels: np.ndarray | str | None = None  # the part map of the episode, or why there is none
    try:  # the scene part under each pixel: an extra of cam.json, so a demo that cannot be replayed only says why
        if variants:  # no replay when no variant has an image encoder to draw
            labels = store_episode_labels(store, cfg.episode, demos)
    except KorolError as exc:
        labels = str(exc)
        print(f"{task}: no CAM shares of the scene's parts: {labels}", flush=True)
    for name, agent, _ in variants:
        encoder, with_dct = agent.feature_encoder()
        summary = export_episode_cam(store, encoder.to(device), with_dct, cfg.episode, cfg.frames, folder / name,
                                     labels=labels)
        print(f"{task}: {name} CAMs of validation episode {cfg.episode} (store episode {summary['episode']}, "
              f"seed {summary['seed']}, strip frames {summary['strip_frames']})", flush=True)
        with make_tracker(task, f"export-cam-{name}", enabled=track, stage="export-cam", method=name) as tracker:
            tracker.log_params({"export_cam": cfg.model_dump(), "task": task, "method": name})
            lifts = {f"cam_lift_{part}": v["lift"] for part, v in (summary["parts"] or {}).items() if v["area_share"] > 0}
            tracker.log_metrics({"cam_scale": summary["scale"], **lifts})
            for f in ("strip.png", "episode.gif", "cam.json"):
                tracker.log_artifact(folder / name / f, f"cam/{name}")

