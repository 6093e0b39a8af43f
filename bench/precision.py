"""Benchmark: the image encoder in float32 against bf16 autocast + channels-last, per image size.

Usage: ``python bench/precision.py [--sizes 64,128,256] [--backbones resnet18] [--seconds 4]``.
Prints images/s of training (batch 8: forward, backward and an Adam step) in two interleaved
rounds per precision, and of encoding (batch 64, eval mode, no gradient: what a refit of K and
evaluation do), on 2 torch threads, with ``korol.models.encoder.ObjectEncoder`` on RGB-D.
"""

from __future__ import annotations

import argparse
import time

import torch

from korol.models.encoder import ObjectEncoder


def train_rate(enc: ObjectEncoder, size: int, seconds: float) -> float:
    opt = torch.optim.Adam(enc.parameters(), 1e-4)
    enc.train()
    x = torch.rand(8, 4, size, size)
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds or n < 2:
        enc(x).square().mean().backward()
        opt.step()
        opt.zero_grad()
        n += 1
    return 8 * n / (time.perf_counter() - start)


@torch.no_grad()
def encode_rate(enc: ObjectEncoder, size: int, seconds: float) -> float:
    enc.eval()
    x = torch.rand(64, 4, size, size)
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds or n < 1:
        enc(x)
        n += 1
    return 64 * n / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="64,128,256")
    parser.add_argument("--backbones", default="resnet18")
    parser.add_argument("--seconds", type=float, default=4.0)
    args = parser.parse_args()
    torch.set_num_threads(2)
    for backbone in args.backbones.split(","):
        for size in map(int, args.sizes.split(",")):
            train = {"float32": [], "bfloat16": []}
            encode = {}
            for round_ in range(2):
                for precision in train:
                    torch.manual_seed(0)
                    enc = ObjectEncoder(4, 8, size, 0, backbone, precision=precision)
                    train_rate(enc, size, 1.0)  # warm-up
                    train[precision].append(train_rate(enc, size, args.seconds))
                    if round_ == 0:
                        encode[precision] = encode_rate(enc, size, args.seconds)
            f32, b16 = train["float32"], train["bfloat16"]
            print(f"{backbone} {size}px  train img/s float32 {' '.join(f'{v:.1f}' for v in f32)}, bfloat16 "
                  f"{' '.join(f'{v:.1f}' for v in b16)} ({sum(b16) / sum(f32):.2f}x);  encode img/s float32 "
                  f"{encode['float32']:.0f}, bfloat16 {encode['bfloat16']:.0f} "
                  f"({encode['bfloat16'] / encode['float32']:.2f}x)", flush=True)


if __name__ == "__main__":
    main()
