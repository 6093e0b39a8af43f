"""KOROL's object-feature extractor f_theta (paper, Method and Table "Hyperparameters of KOROL
Training"): a ResNet over RGB-D (4 channels) or RGB-D plus its DCT (8 channels), global average
pooling, and a head to the m-dimensional object feature. For tasks with a goal, a harmonic
embedding of the 3-D goal (2 frequencies: sin and cos of x * 2^k, k = 0, 1, plus x itself, 15
dims, as PyTorch3D's ``HarmonicEmbedding``) joins the pooled feature before the head. No
pretrained weights are fetched. Input standardisation (per channel for RGB-D, per coefficient for
the DCT, from the store's training stats) is kept as buffers, so it travels with the weights.

Backbones: torchvision's ResNet-18/34/50 (a stride-2 7x7 stem and a stride-2 max pool: a 64 px
frame ends as a 2x2 map), or ``reference``, the network of the KOROL reference code
(hychen-naza/KOROL ``Korol/utils/resnet*.py``, written here from its description): a stride-1
3x3 stem conv and a stride-1 3x3 max pool without padding (H - 2), then four stages of two
residual blocks (64, 128, 256, 512 channels) in which both 3x3 convs of a downsampling block have
stride 2, so each later stage shrinks the map 4x per side, and the downsampling shortcut is two
1x1 stride-2 convs (with bias, no norm). ``stages = 3`` stops after the 256-channel stage, as the
reference's CAM network (``resnet_vis.py``) does: 8x8 at 128 px, 16x16 at 256 px. ``head =
linear`` is that network's single linear layer after pooling (the CAM of Zhou et al. is then
exact); ``mlp`` is the 128-unit ReLU MLP of the training networks. ``norm = group`` puts
GroupNorm (8 groups) where BatchNorm is, so that training and evaluation compute the same
function (BatchNorm normalises by each batch's statistics in train mode and by its running
averages in eval mode).

``pool = keypoints`` replaces the global average pool, which keeps where things are only by
accident, with a spatial soft-argmax (Levine, Finn et al., "End-to-End Training of Deep
Visuomotor Policies", 2016; robomimic's ``SpatialSoftmax``): a 1x1 conv gives ``keypoints`` maps
a_k of the last stage, each a softmax over its h x w positions with a learned temperature, and its
expected image coordinates (x_k, y_k) = sum_ij softmax(a_k)_ij (x_j, y_i), on a [-1, 1] grid of
cell centres. A keypoint moves with what it fires on, nearly linearly in image space, which is
what a Koopman lift that is linear in the object state wants. ``keypoint_depth`` adds each
keypoint's expected depth under the same softmax, from the input's depth channel average-pooled to
the map (standardised as the input is), so that a keypoint is a 3-D point. ``stages = 2`` stops
ResNet-18 after layer2: an 8x8 map at 64 px (the 4-stage network's is 2x2).

``coords`` appends two coordinate channels (x and y on [-1, 1], Liu et al.'s CoordConv, 2018) to
the standardised input, so that the first convolution can tell where it is. ``shift`` is random-
shift augmentation in training (DrQ, Kostrikov et al., 2020; Diffusion Policy's random crop):
each image of a batch is padded by ``shift`` pixels (edge values repeated) and cropped back at a
random offset, in train mode only; evaluation, planning and the CAM see the frame as it is. A
shift moves every keypoint with the image, so what the head learns from it is to read positions
relative to the scene, not to the pixel grid.
"""

from __future__ import annotations

import torch
import torchvision
from torch import nn

from korol.errors import KorolError

__all__ = ["HarmonicEmbedding", "ObjectEncoder", "SpatialSoftArgmax", "random_shift"]

BACKBONES = {"resnet18": 512, "resnet34": 512, "resnet50": 2048, "reference": 512}
GROUPS = 8  # GroupNorm's groups with norm = group


def _norm(kind: str):
    return nn.BatchNorm2d if kind == "batch" else (lambda channels: nn.GroupNorm(GROUPS, channels))


class ReferenceBlock(nn.Module):
    """The reference's residual block: with ``stride`` 2 both 3x3 convs take the stride."""

    def __init__(self, cin: int, cout: int, stride: int, norm) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)
        self.bn1 = norm(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, stride=stride, padding=1, bias=False)
        self.bn2 = norm(cout)
        if stride != 1:
            self.shortcut = nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride), nn.Conv2d(cout, cout, 1, stride=stride))
        else:
            self.shortcut = nn.Identity() if cin == cout else nn.Conv2d(cin, cout, 1)
        self.relu = nn.ReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.bn2(self.conv2(self.relu(self.bn1(self.conv1(x)))))
        return self.relu(out + self.shortcut(x))


def _reference_trunk(in_channels: int, norm) -> tuple[nn.Module, list[nn.Module]]:
    stem = nn.Sequential(nn.Conv2d(in_channels, 64, 3, stride=1, padding=1, bias=False), norm(64), nn.ReLU(),
                         nn.MaxPool2d(kernel_size=3, stride=1))
    stages, cin = [], 64
    for cout, stride in ((64, 1), (128, 2), (256, 2), (512, 2)):
        stages.append(nn.Sequential(ReferenceBlock(cin, cout, stride, norm), ReferenceBlock(cout, cout, 1, norm)))
        cin = cout
    return stem, stages


def _torchvision_trunk(backbone: str, in_channels: int, norm_kind: str) -> tuple[nn.Module, list[nn.Module]]:
    kwargs = {} if norm_kind == "batch" else {"norm_layer": _norm(norm_kind)}
    net = getattr(torchvision.models, backbone)(weights=None, **kwargs)
    net.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
    return nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool), [net.layer1, net.layer2, net.layer3, net.layer4]


def random_shift(image: torch.Tensor, pad: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Return each image of the batch (B, C, H, W) padded by ``pad`` pixels (edges repeated) and
    cropped back to H x W at a uniformly drawn offset in [0, 2 pad] per axis: a shift of up to
    ``pad`` pixels in each direction."""
    if pad <= 0:
        return image
    b, _, h, w = image.shape
    padded = nn.functional.pad(image, (pad, pad, pad, pad), mode="replicate")
    oy, ox = (torch.randint(0, 2 * pad + 1, (b,), generator=generator, device=image.device) for _ in range(2))
    rows = (oy[:, None] + torch.arange(h, device=image.device))[:, None, :, None]  # (B, 1, H, 1)
    cols = (ox[:, None] + torch.arange(w, device=image.device))[:, None, None, :]  # (B, 1, 1, W)
    batch = torch.arange(b, device=image.device)[:, None, None, None]
    channels = torch.arange(image.shape[1], device=image.device)[None, :, None, None]
    return padded[batch, channels, rows, cols]


def _stage_channels(backbone: str, stages: int) -> int:
    expansion = 4 if backbone == "resnet50" else 1
    return 64 * 2 ** (stages - 1) * expansion


class HarmonicEmbedding(nn.Module):
    """x (..., d) -> [sin(x_i 2^k), cos(x_i 2^k), x]: d * (2 * n_harmonics + 1) dims."""

    def __init__(self, n_harmonics: int = 2) -> None:
        super().__init__()
        self.register_buffer("frequencies", 2.0 ** torch.arange(n_harmonics, dtype=torch.float32))

    def output_dim(self, d: int) -> int:
        return d * (2 * len(self.frequencies) + 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        embed = (x[..., None] * self.frequencies).flatten(-2)  # (..., d * n_harmonics), d-major
        return torch.cat([embed.sin(), embed.cos(), x], dim=-1)


class SpatialSoftArgmax(nn.Module):
    """Feature map (B, C, h, w) [+ depth (B, 1, h, w)] -> keypoints (B, K, 2 or 3): the expected
    (x, y) [and depth] of each of K softmax maps over the positions; ``attention`` gives the maps."""

    def __init__(self, in_channels: int, keypoints: int, height: int, width: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(in_channels, keypoints, kernel_size=1)
        self.log_temperature = nn.Parameter(torch.zeros(()))  # softmax(a / T), T = exp(.) learned
        ys = (torch.arange(height, dtype=torch.float32) + 0.5) / height * 2 - 1  # cell centres in [-1, 1]
        xs = (torch.arange(width, dtype=torch.float32) + 0.5) / width * 2 - 1
        grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
        self.register_buffer("grid", torch.stack([grid_x, grid_y]).reshape(2, -1))  # (2, h*w): x, y

    def attention(self, fmap: torch.Tensor) -> torch.Tensor:
        """Return the K softmax maps (B, K, h, w), each summing to 1."""
        logits = self.proj(fmap)  # (B, K, h, w)
        b, k, h, w = logits.shape
        weights = torch.softmax(logits.reshape(b, k, h * w) / self.log_temperature.exp(), dim=-1)
        return weights.reshape(b, k, h, w)

    def forward(self, fmap: torch.Tensor, depth: torch.Tensor | None = None) -> torch.Tensor:
        weights = self.attention(fmap).flatten(-2)  # (B, K, h*w)
        points = weights @ self.grid.T  # (B, K, 2)
        if depth is not None:
            points = torch.cat([points, weights @ depth.flatten(-2).transpose(1, 2)], dim=-1)  # (B, K, 3)
        return points


class ObjectEncoder(nn.Module):
    """f_theta: image (B, C, H, W) [+ goal (B, g)] -> object feature (B, m).

    ``feature_map`` gives the last convolutional stage (B, C, h, w) for class activation maps.
    """

    def __init__(
        self,
        in_channels: int,
        feature_size: int,
        image_size: int,
        goal_dim: int = 0,
        backbone: str = "resnet18",
        head_hidden: int = 128,
        stages: int = 4,
        head: str = "mlp",
        norm: str = "batch",
        precision: str = "float32",
        pool: str = "average",
        keypoints: int = 16,
        keypoint_depth: bool = False,
        coords: bool = False,
        shift: int = 0,
    ) -> None:
        super().__init__()
        if precision not in ("float32", "bfloat16"):
            raise KorolError(f"encoder: precision float32 or bfloat16, got {precision!r}")
        if backbone not in BACKBONES:
            raise KorolError(f"unknown backbone {backbone!r}; known: {', '.join(BACKBONES)}")
        if in_channels not in (4, 8):
            raise KorolError(f"the encoder takes 4 (RGB-D) or 8 (RGB-D + DCT) channels, got {in_channels}")
        if (stages not in (1, 2, 3, 4) or head not in ("mlp", "linear") or norm not in ("batch", "group")
                or pool not in ("average", "keypoints") or keypoints < 1 or shift < 0):
            raise KorolError(f"encoder: stages 1-4, head mlp or linear, norm batch or group, pool average or "
                             f"keypoints, keypoints >= 1, shift >= 0 (got {stages}, {head}, {norm}, {pool}, "
                             f"{keypoints}, {shift})")
        self.config = {"in_channels": in_channels, "feature_size": feature_size, "image_size": image_size,
                       "goal_dim": goal_dim, "backbone": backbone, "head_hidden": head_hidden,
                       "stages": stages, "head": head, "norm": norm, "precision": precision}
        if pool == "keypoints":  # recorded only when set: checkpoints of average pooling keep their config
            self.config.update(pool=pool, keypoints=keypoints, keypoint_depth=keypoint_depth)
        if coords:
            self.config["coords"] = True
        if shift:
            self.config["shift"] = shift
        self.coords, self.shift = coords, shift
        self.bf16 = precision == "bfloat16"
        stem_in = in_channels + (2 if coords else 0)
        if backbone == "reference":
            self.stem, trunk = _reference_trunk(stem_in, _norm(norm))
        else:
            self.stem, trunk = _torchvision_trunk(backbone, stem_in, norm)
        self.stages = nn.Sequential(*trunk[:stages])
        self.harmonic = HarmonicEmbedding(2) if goal_dim else None
        goal_embed = self.harmonic.output_dim(goal_dim) if self.harmonic is not None else 0
        pooled = _stage_channels(backbone, stages)
        self.keypoints: SpatialSoftArgmax | None = None
        self.keypoint_depth = keypoint_depth
        if pool == "keypoints":
            with torch.no_grad():
                side = self.stages(self.stem(torch.zeros(1, stem_in, image_size, image_size))).shape[-1]
            self.keypoints = SpatialSoftArgmax(pooled, keypoints, side, side)
            pooled = keypoints * (3 if keypoint_depth else 2)
        if head == "linear":
            self.head = nn.Sequential(nn.Linear(pooled + goal_embed, feature_size))
        else:
            self.head = nn.Sequential(
                nn.Linear(pooled + goal_embed, head_hidden), nn.ReLU(),
                nn.Linear(head_hidden, feature_size),
            )
        self.register_buffer("input_mean", torch.zeros(in_channels, image_size, image_size))
        self.register_buffer("input_std", torch.ones(in_channels, image_size, image_size))
        if self.bf16:  # oneDNN's bf16 convolutions want NHWC
            self.stem.to(memory_format=torch.channels_last)
            self.stages.to(memory_format=torch.channels_last)

    def set_normalisation(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Set the input standardisation, broadcastable to (C, H, W); tiny stds count as 1."""
        mean = torch.as_tensor(mean, dtype=torch.float32).expand_as(self.input_mean)
        std = torch.as_tensor(std, dtype=torch.float32).expand_as(self.input_std)
        self.input_mean.copy_(mean)
        self.input_std.copy_(torch.where(std < 1e-6, torch.ones_like(std), std))

    def feature_map(self, image: torch.Tensor) -> torch.Tensor:
        """Return the last convolutional stage's map (B, C_last, h, w), in float32.

        With ``precision: bfloat16`` the convolutional trunk runs under bf16 autocast on
        channels-last tensors (the input standardisation, the head and everything after the
        encoder, the Koopman fit and rollout included, stay float32 or float64)."""
        x = (image - self.input_mean) / self.input_std
        if self.coords:
            b, _, h, w = x.shape
            ys = torch.linspace(-1.0, 1.0, h, device=x.device, dtype=x.dtype).view(1, 1, h, 1).expand(b, 1, h, w)
            xs = torch.linspace(-1.0, 1.0, w, device=x.device, dtype=x.dtype).view(1, 1, 1, w).expand(b, 1, h, w)
            x = torch.cat([x, xs, ys], dim=1)
        if not self.bf16:
            return self.stages(self.stem(x))
        with torch.autocast(device_type=x.device.type, dtype=torch.bfloat16):
            y = self.stages(self.stem(x.contiguous(memory_format=torch.channels_last)))
        return y.float().contiguous()

    def pool(self, fmap: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
        """Return what the head reads of the map (B, P): its channel means (``average``), or the
        keypoints flattened (``keypoints``: x_1, y_1 [, d_1], x_2, ...)."""
        if self.keypoints is None:
            return fmap.mean(dim=(-2, -1))  # (B, C_last)
        depth = None
        if self.keypoint_depth:  # channel 3 is depth, standardised as the trunk sees it
            d = (image[:, 3:4] - self.input_mean[3:4]) / self.input_std[3:4]
            depth = nn.functional.adaptive_avg_pool2d(d, fmap.shape[-2:])
        return self.keypoints(fmap, depth).flatten(1)

    def forward(self, image: torch.Tensor, goal: torch.Tensor | None = None) -> torch.Tensor:
        if self.training and self.shift:
            image = random_shift(image, self.shift)  # the keypoints' depth is read from the same shifted frame
        return self.from_pooled(self.pool(self.feature_map(image), image), goal)

    def from_pooled(self, pooled: torch.Tensor, goal: torch.Tensor | None = None) -> torch.Tensor:
        """Return the feature (B, m) from what ``pool`` gave (B, P) [and the goal (B, g)]: the
        head's part of ``forward``, for callers that also read the pooled layer."""
        if self.harmonic is not None:
            if goal is None:
                raise KorolError("this encoder was built for a task with a goal: pass the goal")
            pooled = torch.cat([pooled, self.harmonic(goal)], dim=-1)
        return self.head(pooled)


def encoder_adam(params, lr: float, device: torch.device) -> torch.optim.Adam:
    """Adam (betas 0.9, 0.999) for a model with an image encoder: torch's fused kernel where the
    device has one (CPU, CUDA). It is the same update up to float rounding (a step on 100 k
    parameters: 0.01% of them differ in the last bit), and on ResNet-18's 11 M parameters it
    takes 7.3 ms against 27 ms for the per-tensor loop (2-core CPU), a fifth of a KOROL or BC
    training step at 64 px (``make bench-ratios``)."""
    fused = device.type in ("cpu", "cuda")
    return torch.optim.Adam(params, lr=lr, betas=(0.9, 0.999), fused=fused or None)
