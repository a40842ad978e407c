"""Seconds per training step (forward + backward + Adam) and peak memory, per preset, on sim-train pairs.

    .venv/bin/python benchmarks/bench_train.py [--method posdiffnet] [--presets mini,reference,paper]
        [--pairs 5] [--device cpu|cuda] [--threads 2] [-o key=value ...]

For each preset: build the method as ``regbench train`` does, run one warm-up step, then ``--pairs`` steps on the
first pairs of ``sim-train`` (Gaussian augmentation sigma 0.25 m, the shipped recipe); it prints the median step
time (data loading and the voxel pyramid included, as in training) and the peak memory (resident set on the
CPU, allocated CUDA memory on a GPU). This is the "short GPU training check of the paper preset" of the training
issue where a GPU exists: ``--presets paper --device cuda``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from regbench.config import parse_assignments  # noqa: E402
from regbench.engine.worker import _PeakMemory  # noqa: E402
from regbench.train.data import DEFAULT_AUGMENT, PairSource  # noqa: E402
from regbench.train.trainer import TrainOptions, build_trainable  # noqa: E402


def bench(method_name: str, preset: str, pairs: int, device: str, threads: int, overrides: dict) -> dict:
    import torch

    opts = TrainOptions(method=method_name, split="sim-train", preset=preset, device=device, threads=threads,
                        method_overrides=overrides)
    method = build_trainable(opts)
    torch.set_num_threads(threads)
    model = method.build_model().to(device).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4, weight_decay=1e-6)
    data = PairSource("sim-train", limit=pairs + 1, augment=DEFAULT_AUGMENT)
    times = []
    if device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()
    with _PeakMemory() as peak:
        for k in range(pairs + 1):
            start = time.perf_counter()
            pair, seed = data.training_pair(k, 1234, 1)
            torch.manual_seed(seed)
            optimizer.zero_grad(set_to_none=True)
            method.training_losses(model, pair.source, pair.target, pair.T_gt)["loss"].backward()
            optimizer.step()
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            if k:  # the first step warms up
                times.append(time.perf_counter() - start)
    memory = torch.cuda.max_memory_allocated() / 2**20 if device.startswith("cuda") else peak.mb
    return {"preset": preset, "median_s": statistics.median(times), "best_s": min(times), "peak_mb": memory}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--method", default="posdiffnet")
    parser.add_argument("--presets", default="mini")
    parser.add_argument("--pairs", type=int, default=5)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("-o", dest="opts", action="append", default=[])
    args = parser.parse_args()
    overrides = parse_assignments(args.opts, "-o")
    print("| method | preset | device | step median (s) | step best (s) | peak memory (MB) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for preset in args.presets.split(","):
        r = bench(args.method, preset, args.pairs, args.device, args.threads, overrides)
        print(f"| {args.method} | {preset} | {args.device} | {r['median_s']:.2f} | {r['best_s']:.2f} | "
              f"{r['peak_mb']:.0f} |", flush=True)


if __name__ == "__main__":
    main()
