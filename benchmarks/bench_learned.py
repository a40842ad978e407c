"""Forward time per pair of the learned baselines, ``geotransformer`` and ``dcp``, mini and paper presets, side by
side with ``posdiffnet-nodiff`` (the GeoTransformer-like PosDiffNet variant) of the same preset family.

    .venv/bin/python benchmarks/bench_learned.py [--kitti ../shared/data/kitti] [--repeats 3] [--threads 2]
        [--presets mini,paper] [--paper-points N] [--paper-repeats 1]

The pair is KITTI sequence 00 frames 0 -> 1 of the shared slice (about 124k raw points each), or a synthetic
scene when the slice is absent. Per method and preset:

- prep: what runs on the CPU before the network (geotransformer: voxel pyramid, neighbourhoods and the
  point-to-node partition; dcp: crop, voxelisation and the 1024-point sample), uncached;
- forward: the network with matching and registration (device synchronised), median and best of ``--repeats``
  after one warm-up (paper preset: ``--paper-repeats`` timed runs, no warm-up);
- peak: the resident-memory high-water mark during forward on the CPU, the peak allocated CUDA memory on a GPU.

Weights are random (the timing does not depend on them, except through how many correspondences LGR sees).
With CUDA present every row is measured on the GPU too.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from bench_posdiffnet import load_pair  # noqa: E402

from regbench import config as config_mod  # noqa: E402
from regbench.engine.worker import _PeakMemory  # noqa: E402
from regbench.registry import methods  # noqa: E402


def prepared(name: str, method, src: np.ndarray, tgt: np.ndarray, device):
    """(seconds of CPU preparation, a zero-argument forward of the network on the prepared pair, points)."""
    model = method.model
    start = time.perf_counter()
    if name == "dcp":
        x, y = method._inputs(model, method.prepare(src, tgt))
        prep = time.perf_counter() - start
        return prep, lambda: model(x, y), f"{len(x)}/{len(y)}"
    if name == "geotransformer":
        from regbench.methods.geotransformer.model import make_pair

        ps, pt = method.prepare(src, tgt)  # uncached
        prep = time.perf_counter() - start
        pair = make_pair(ps, pt, method.config, device)
        return prep, lambda: model(pair), f"{len(ps.points[0])}/{len(pt.points[0])}"
    from regbench.methods.nn.batch import make_batch
    from regbench.methods.nn.pyramid import build_pyramid

    ps, pt = build_pyramid(src, method._params), build_pyramid(tgt, method._params)
    prep = time.perf_counter() - start
    batch = make_batch(ps, pt, method.config, device)
    return prep, lambda: model(batch), f"{len(ps.points[0])}/{len(pt.points[0])}"


def measure(name: str, overrides: dict[str, str], src, tgt, repeats: int, warmup: bool, threads: int) -> dict:
    import torch

    cls = methods.get(name)
    method = cls(config_mod.build(cls.Config, {**overrides, "checkpoint": "random"}), threads=threads)
    torch.set_num_threads(threads)
    device = next(method.model.parameters()).device
    cuda = device.type == "cuda"
    prep, run, points = prepared(name, method, src, tgt, device)

    def forward() -> float:
        if cuda:
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        with torch.inference_mode():
            run()
        if cuda:
            torch.cuda.synchronize()
        return time.perf_counter() - t0

    if warmup:
        forward()
    times, peak = [], 0.0
    for _ in range(repeats):
        if cuda:
            torch.cuda.reset_peak_memory_stats(device)
            times.append(forward())
            peak = max(peak, torch.cuda.max_memory_allocated(device) / 2**20)
        else:
            with _PeakMemory() as mem:
                times.append(forward())
            peak = max(peak, mem.mb)
    params = sum(p.numel() for p in method.model.parameters())
    return {"points": points, "prep": prep, "forward": statistics.median(times), "best": min(times), "peak": peak,
            "params": params}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kitti", type=Path, default=REPO.parent / "shared" / "data" / "kitti")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--presets", default="mini,paper")
    ap.add_argument("--paper-points", type=int, default=0, help="max_points of geotransformer's paper preset")
    ap.add_argument("--paper-repeats", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--methods", default="geotransformer,dcp,posdiffnet-nodiff")
    args = ap.parse_args()

    import torch

    src, tgt, what = load_pair(args.kitti)
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    print(f"pair: {what}; torch {torch.__version__}, {args.threads} CPU threads; devices: {', '.join(devices)}")
    header = (f"{'preset':7s} {'method':18s} {'device':7s} {'params':>9s} {'points':>12s} {'prep s':>7s} "
              f"{'forward s':>10s} {'(best)':>8s} {'peak MB':>8s}")
    print(header + "\n" + "-" * len(header))
    for preset in args.presets.split(","):
        repeats = args.paper_repeats if preset == "paper" else args.repeats
        for device in devices:
            for name in args.methods.split(","):
                overrides = {"preset": preset, "device": device}
                if preset == "paper" and args.paper_points and name != "dcp":
                    overrides["max_points"] = str(args.paper_points)
                r = measure(name, overrides, src, tgt, repeats, warmup=repeats > 1, threads=args.threads)
                print(f"{preset:7s} {name:18s} {device:7s} {r['params']:9d} {r['points']:>12s} {r['prep']:7.2f} "
                      f"{r['forward']:10.3f} {r['best']:8.3f} {r['peak']:8.0f}", flush=True)


if __name__ == "__main__":
    main()
