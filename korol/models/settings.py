"""The typed ``encoder:`` block of an image variant. Apart from the encoder itself, so that a
method's settings (``korol.methods``) name it without importing torch or the network: editing
``encoder.py`` changes the code hash of the image methods only."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from korol.settings import Settings

__all__ = ["EncoderSettings"]


class EncoderSettings(Settings):
    """The image encoder shared by the image methods (``korol.models.encoder.ObjectEncoder``);
    typed once, written once in params.yaml (a YAML anchor) and reused by each variant."""

    feature_size: int = Field(8, gt=0)
    backbone: Literal["resnet18", "resnet34", "resnet50", "reference"] = "resnet18"  # reference: the KOROL code's own
    channels: str = Field("rgbd", pattern="^(rgbd|rgbd\\+dct)$")  # rgbd+dct: the paper's 8 channels
    stages: Literal[1, 2, 3, 4] = 4  # 3: stop at the 256-channel stage (the reference's CAM network); 2: 8x8 at 64 px
    head: Literal["mlp", "linear"] = "mlp"  # pooled -> 128 -> ReLU -> m | one linear layer (exact CAM)
    norm: Literal["batch", "group"] = "batch"  # BatchNorm (the reference) | GroupNorm, the same in train and eval
    precision: Literal["float32", "bfloat16"] = "float32"  # bfloat16: the trunk under bf16 autocast, channels-last
    # what the head reads of the last map: its channel means (the reference) | a spatial soft-argmax,
    # the expected (x, y) of each of ``keypoints`` softmax maps [and its depth] (robomimic's head)
    pool: Literal["average", "keypoints"] = "average"
    keypoints: int = Field(default=16, gt=0)
    keypoint_depth: bool = False
    coords: bool = False  # two coordinate channels (x, y on [-1, 1]) beside the input (CoordConv)
    shift: int = Field(default=0, ge=0)  # random-shift augmentation in training: pad and crop back, pixels
