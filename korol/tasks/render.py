"""Fast offscreen RGB-D rendering of a MuJoCo model from a fixed camera, on CPU.

Measured on this 2-core machine (EGL over llvmpipe): multisampling, shadows, reflections and the
skybox cost ~10x in frames/s and add nothing a feature extractor needs, so they are off. Depth
from ``mujoco.Renderer`` is already in metres; the far background (zfar x extent) is clipped to
``depth_far``.
"""

from __future__ import annotations

import os

import numpy as np

from korol.tasks.registry import CameraSpec

__all__ = ["RgbdRenderer", "made_contexts"]

_MADE = [0]  # GL contexts this process made, closed or not


def made_contexts() -> int:
    """How many GL contexts this process has made. ``korol.workers`` forks only at 0: a child
    forked after one, even a closed one, inherits the GL driver's state (Mesa's EGL display and
    its threads), and its own first context then hangs (seen in the pytest process)."""
    return _MADE[0]


class RgbdRenderer:
    """Renders (rgb uint8 (H, W, 3), depth float32 metres (H, W)) of ``data`` for one model."""

    def __init__(self, model, size: int, camera: CameraSpec, depth_far: float = 10.0) -> None:
        os.environ.setdefault("MUJOCO_GL", "egl")
        import mujoco

        self._mujoco = mujoco
        model.vis.quality.offsamples = 0  # read when the GL context is made: set it first
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, size)
        model.vis.global_.offheight = max(model.vis.global_.offheight, size)
        _MADE[0] += 1  # before: a Renderer that fails part-way may have made its context
        self.renderer = mujoco.Renderer(model, height=size, width=size)
        flags = self.renderer.scene.flags
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                     mujoco.mjtRndFlag.mjRND_SKYBOX):
            flags[flag] = 0
        self.camera = self._make_camera(model, camera)
        self.depth_far = depth_far

    def _make_camera(self, model, spec: CameraSpec):
        mujoco = self._mujoco
        if spec.name is not None:
            cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, spec.name)
            if cam_id < 0:
                raise ValueError(f"camera {spec.name!r} is not in the model")
            return cam_id
        cam = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(model, cam)
        if spec.lookat is not None:
            cam.lookat[:] = spec.lookat
        cam.distance, cam.azimuth, cam.elevation = spec.distance, spec.azimuth, spec.elevation
        return cam

    def render(self, data) -> tuple[np.ndarray, np.ndarray]:
        """Return RGB and depth (metres, clipped at ``depth_far``) of the current ``data``."""
        r = self.renderer
        r.update_scene(data, camera=self.camera)
        rgb = r.render().copy()
        r.enable_depth_rendering()
        r.update_scene(data, camera=self.camera)
        depth = np.minimum(r.render(), self.depth_far).astype(np.float32)
        r.disable_depth_rendering()
        return rgb, depth

    def segment(self, data) -> np.ndarray:
        """Return the geom id seen at each pixel (H, W) int32 of the current ``data``, -1 where
        no geom is (the background) or another kind of object (a site, a skin) is in front."""
        mujoco, r = self._mujoco, self.renderer
        r.enable_segmentation_rendering()
        r.update_scene(data, camera=self.camera)
        ids = r.render().copy()  # (H, W, 2): object id, object type
        r.disable_segmentation_rendering()
        return np.where(ids[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), ids[..., 0], -1).astype(np.int32)

    def close(self) -> None:
        self.renderer.close()
