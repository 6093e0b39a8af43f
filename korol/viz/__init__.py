"""Pictures of what the learned models look at (class activation maps of the object features)."""

from korol.viz.cam import (
    combine_cams,
    episode_cams,
    export_episode_cam,
    head_jacobian,
    linearised_cam,
    overlay,
    strip_image,
)

__all__ = [
    "combine_cams", "episode_cams", "export_episode_cam", "head_jacobian", "linearised_cam", "overlay",
    "strip_image",
]
