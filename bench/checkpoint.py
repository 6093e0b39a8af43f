"""What the checkpoint checksum costs: save and load of a KOROL-sized ``latest.pt`` with and without it.

The payload is what ``KorolTrainer.state`` holds for the default profile: a ResNet-18 encoder's
state dict, Adam's two moments of it, and a lifted K (p = 570). Prints seconds per save and per
load, plain ``torch.save``/``torch.load`` against ``save_checkpoint``/``read_checkpoint``.

    .venv/bin/python bench/checkpoint.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from korol.checkpoint import payload_digest, read_checkpoint, save_checkpoint
from korol.models.encoder import ObjectEncoder


def _payload() -> dict:
    encoder = ObjectEncoder(4, 8, 64, 0, "resnet18")
    params = [p for p in encoder.parameters()]
    optimiser = torch.optim.Adam(params)
    for p in params:
        p.grad = torch.zeros_like(p)
    optimiser.step()
    return {"state": {"encoder": encoder.state_dict(), "optimiser": optimiser.state_dict(),
                      "K": torch.randn(570, 570, dtype=torch.float64), "epoch": 1}}


def _best(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    payload = _payload()
    with tempfile.TemporaryDirectory() as tmp:
        plain, checked = Path(tmp) / "plain.pt", Path(tmp) / "checked.pt"
        save_plain = _best(lambda: torch.save(payload, plain), args.repeats)
        save_checked = _best(lambda: save_checkpoint(checked, payload), args.repeats)
        load_plain = _best(lambda: torch.load(plain, weights_only=True), args.repeats)
        load_checked = _best(lambda: read_checkpoint(checked, "checkpoint", ""), args.repeats)
        digest = _best(lambda: payload_digest(payload), args.repeats)
        size = checked.stat().st_size / 1e6
    print(f"latest.pt-sized payload: {size:.0f} MB (best of {args.repeats})")
    print(f"  save: torch.save {save_plain:.3f} s, save_checkpoint {save_checked:.3f} s")
    print(f"  load: torch.load {load_plain:.3f} s, read_checkpoint {load_checked:.3f} s")
    print(f"  the checksum alone (payload_digest): {digest:.3f} s")


if __name__ == "__main__":
    main()
