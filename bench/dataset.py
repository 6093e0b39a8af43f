"""Benchmark: Zarr store build and window sampling, each against the raw cost of the same bytes.

Usage: ``python bench/dataset.py [--demos data/demos/door] [--task door] [--windows 2000]``.

* Build: ``build_store`` (read episodes, quantise depth, DCT, compress, crc) in frames/s and MB/s
  of array data written, against reading the same episode files and saving the same arrays as
  raw ``.npy`` (no DCT, no compression).
* Sampler: ``WindowDataset`` items (image at t0 with DCT channels, 41 states) in windows/s,
  in memory and read through zarr, against gathering the same bytes from plain numpy arrays.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from korol.data.episodes import read_episode
from korol.data.sampler import WindowDataset
from korol.data.store import build_store, open_store


def _raw_build(files: list[Path], out: Path) -> tuple[float, int]:
    """Read the episodes and write the same rows uncompressed, without the DCT."""
    start = time.perf_counter()
    nbytes = 0
    for i, f in enumerate(files):
        ep = read_episode(f)
        rows = {
            "robot_state": ep.robot_state.astype(np.float32), "object_state": ep.object_state.astype(np.float32),
            "rgbd": np.concatenate([np.moveaxis(ep.rgb, -1, 1), ep.depth_mm[:, None].astype(np.uint8)], 1),
        }
        for key, value in rows.items():
            np.save(out / f"{i}_{key}.npy", value)
            nbytes += value.nbytes
    return time.perf_counter() - start, nbytes


def _time_items(data: WindowDataset, order: np.ndarray) -> float:
    start = time.perf_counter()
    for i in order:
        data[int(i)]
    return len(order) / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=Path, default=Path("data/demos/door"))
    parser.add_argument("--task", default="door")
    parser.add_argument("--windows", type=int, default=2000)
    parser.add_argument("--horizon", type=int, default=40)
    args = parser.parse_args()
    files = sorted(args.demos.glob("episode_*.npz"))
    clip = 2.0
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        report = build_store(args.task, args.demos, tmp / "s.zarr", depth_clip=clip, chunk_frames=256,
                             val_fraction=0.2, seed=0, progress=False)
        raw_dir = tmp / "raw"
        raw_dir.mkdir()
        raw_s, raw_bytes = _raw_build(files, raw_dir)
        mb = report.raw_bytes / 1e6
        print(f"build   {report.frames / report.seconds:7.0f} frames/s  {mb / report.seconds:6.1f} MB/s of arrays  "
              f"({report.episodes} episodes, {report.frames} frames, {report.bytes / report.frames / 1024:.1f} "
              f"KiB/frame stored, {report.raw_bytes / report.bytes:.2f}x compression)")
        print(f"  raw   {report.frames / raw_s:7.0f} frames/s  {raw_bytes / 1e6 / raw_s:6.1f} MB/s "
              f"(read episodes, save .npy, no DCT or compression): store build is "
              f"{report.seconds / raw_s:.1f}x the raw cost")

        store = open_store(tmp / "s.zarr")
        order = np.random.default_rng(0).permutation(10**6)
        for in_memory in (True, False):
            data = WindowDataset(store, store.train_episodes, args.horizon, in_memory=in_memory)
            idx = order[order < len(data)][: args.windows if in_memory else args.windows // 10]
            rate = _time_items(data, idx)
            label = "in memory" if in_memory else "from zarr"
            print(f"sampler {rate:7.0f} windows/s ({label}; image 8x{store.array('rgbd').shape[2]}^2 + "
                  f"{args.horizon + 1} states)")
        # Raw: the same bytes gathered from plain numpy arrays.
        rgbd, dct = np.asarray(store.array("rgbd")[:]), np.asarray(store.array("dct")[:])
        states = np.asarray(store.array("robot_state")[:])
        objects = np.asarray(store.array("object_state")[:])
        data = WindowDataset(store, store.train_episodes, args.horizon)
        starts = store.episode_starts[data.index[:, 0]] + data.index[:, 1]
        sel = starts[order[order < len(starts)][: args.windows]]
        start = time.perf_counter()
        for lo in sel:
            _ = (rgbd[lo].astype(np.float32), dct[lo].astype(np.float32),
                 states[lo:lo + args.horizon + 1].copy(), objects[lo:lo + args.horizon + 1].copy())
        raw_rate = len(sel) / (time.perf_counter() - start)
        in_mem = _time_items(data, order[order < len(data)][: args.windows])
        print(f"  raw   {raw_rate:7.0f} windows/s (numpy gather of the same bytes): in-memory sampler "
              f"runs at {in_mem / raw_rate:.2f}x the raw rate")


if __name__ == "__main__":
    main()
