"""PosDiffNet speed and memory per pair: the mini, reference and paper presets, full model against nodiff.

    .venv/bin/python benchmarks/bench_posdiffnet.py [--kitti ../shared/data/kitti] [--repeats 3]
        [--presets mini,reference,paper] [--paper-points N] [--paper-repeats 1] [--threads 2]

The pair is KITTI sequence 00 frames 0 -> 1 of the shared slice (about 124k raw points each), or a synthetic
scene when the slice is absent. Per preset and method it reports:

- prep: the voxel pyramid and neighbourhoods of both scans (CPU, KD-tree), uncached: the data loader's work in
  the paper's timing, so *not* part of "forward";
- forward: the network plus matching plus local-to-global registration, the paper's "inference time" (device
  synchronised before and after; the two methods' forwards alternate, so that the machine's load hits both
  alike); median and best over ``--repeats`` after one warm-up (the ratio uses the best: on a shared machine it
  is the least disturbed) (the paper preset: ``--paper-repeats``, default one timed run without warm-up);
- peak: the resident-memory high-water mark during forward on the CPU, or the peak allocated CUDA memory;
- cpu: the forward's CPU time of this process (best of the repeats): on a shared machine the wall time of one
  process follows the load of the others, its CPU time much less; the script prints both ratios;
- ODE evals: evaluations of the Beltrami and transformer ODE functions (random weights: an adaptive solver's
  count with trained weights will differ).

``--profile`` adds, per preset, where the forward's CPU time goes (backbone, windows, diffusion: kNN graphs and
graph learner, patch and point level, transformer, matching + LGR), from cProfile with a CPU-time clock.

Weights are random (the shipped ones come with the training issue); speed does not depend on them except through
the adaptive solver's step count. With CUDA present every row is measured on the GPU too.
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

from regbench import config as config_mod  # noqa: E402
from regbench.engine.worker import _PeakMemory  # noqa: E402
from regbench.registry import methods  # noqa: E402


def load_pair(kitti: Path) -> tuple[np.ndarray, np.ndarray, str]:
    scans = kitti / "sequences" / "00" / "velodyne"
    if (scans / "000001.bin").is_file():
        read = [np.fromfile(scans / f"00000{i}.bin", np.float32).reshape(-1, 4)[:, :3] for i in (0, 1)]
        return read[0], read[1], "KITTI 00 frames 0->1"
    sys.path.insert(0, str(REPO / "tests"))
    from conftest import structured_scene

    src = structured_scene(np.random.default_rng(0), 60000)
    return src, src + np.float32([0.8, 0.1, 0.0]), "synthetic scene (shared KITTI slice not found)"


class Runner:
    """One method's network and batch for the pair, and its timed forwards (wall, CPU, peak memory)."""

    def __init__(self, name: str, overrides: dict[str, str], src: np.ndarray, tgt: np.ndarray, threads: int):
        import torch

        from regbench.methods.nn.batch import make_batch
        from regbench.methods.nn.pyramid import build_pyramid

        cls = methods.get(name)
        method = cls(config_mod.build(cls.Config, overrides), threads=threads)
        torch.set_num_threads(threads)
        self.model, config = method.model, method.config
        self.device = next(self.model.parameters()).device
        self.cuda = self.device.type == "cuda"
        start = time.perf_counter()
        ps, pt = build_pyramid(src, method._params), build_pyramid(tgt, method._params)
        self.prep = time.perf_counter() - start
        self.points = f"{len(ps.points[0])}/{len(pt.points[0])}"
        self.batch = make_batch(ps, pt, config, self.device)
        self.times: list[float] = []
        self.cpu_times: list[float] = []
        self.peak = 0.0
        self.info: dict = {}

    def forward(self, timed: bool = True) -> None:
        import torch

        if self.cuda:
            torch.cuda.reset_peak_memory_stats(self.device)
            torch.cuda.synchronize()
        with _PeakMemory() as mem:
            t0, c0 = time.perf_counter(), time.process_time()
            with torch.inference_mode():
                _, self.info = self.model(self.batch)
            if self.cuda:
                torch.cuda.synchronize()
            cpu, seconds = time.process_time() - c0, time.perf_counter() - t0
        if timed:
            self.times.append(seconds)
            self.cpu_times.append(cpu)
            self.peak = max(self.peak, torch.cuda.max_memory_allocated(self.device) / 2**20 if self.cuda else mem.mb)

    def result(self) -> dict:
        info = self.info
        return {"points": self.points, "prep": self.prep, "forward": statistics.median(self.times),
                "best": min(self.times), "cpu": min(self.cpu_times),
                "profile": profile(self.model, self.batch) if PROFILE else None, "peak": self.peak,
                "evals": f"{info['beltrami_evaluations']}/{info['transformer_evaluations']}",
                "device": str(self.device)}


def measure(names: tuple[str, ...], overrides: dict[str, str], src: np.ndarray, tgt: np.ndarray, repeats: int,
            warmup: bool, threads: int) -> dict[str, dict]:
    """The methods' forwards taken in turn (A B A B ...), so that a change in the machine's load hits all alike."""
    runners = {name: Runner(name, overrides, src, tgt, threads) for name in names}
    for runner in runners.values() if warmup else ():
        runner.forward(timed=False)
    for _ in range(repeats):
        for runner in runners.values():
            runner.forward()
    return {name: runner.result() for name, runner in runners.items()}


PROFILE = False


def profile(model, batch) -> dict[str, float]:
    """CPU seconds of one forward by part (cProfile, process-time clock; the parts overlap only as nested)."""
    import cProfile
    import pstats

    import torch

    prof = cProfile.Profile(time.process_time)
    with torch.inference_mode():
        prof.enable()
        model(batch)
        prof.disable()
    stats = pstats.Stats(prof).stats  # {(file, line, name): (cc, nc, tt, ct, callers)}

    def top(file_end: str, name: str) -> float:
        """The cumulative time of the outermost such function (nested calls are inside it)."""
        return max([v[3] for (f, _, n), v in stats.items() if f.endswith(file_end) and n == name] or [0.0])

    def called_from(file_end: str, name: str, caller_file: str) -> float:
        return sum(ct for (f, _, n), v in stats.items() if f.endswith(file_end) and n == name
                   for (cf, _, _), (_, _, _, ct) in v[4].items() if cf.endswith(caller_file))

    total, encode = top("model.py", "forward"), top("model.py", "encode")
    # the point diffusion runs in forward, after the patch matching (it skips the points no chosen patch holds)
    points = sum(ct for (f, _, n), v in stats.items() if f.endswith("model.py") and n == "_point_features"
                 for (cf, _, cn), (_, _, _, ct) in v[4].items() if cf.endswith("model.py") and cn == "forward")
    return {"forward": total, "backbone": top("kpconv.py", "forward"), "windows": top("window.py", "forward"),
            "diffusion": top("model.py", "_diffuse") + points,
            "of which kNN": called_from("graph.py", "knn_graph", "beltrami.py"),
            "transformer": top("model.py", "_transform"), "matching + LGR": total - encode - points}


def main() -> None:
    global PROFILE
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kitti", type=Path, default=REPO.parent / "shared" / "data" / "kitti")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--presets", default="mini,reference,paper")
    ap.add_argument("--paper-points", type=int, default=0, help="max_points of the paper preset (0: its own)")
    ap.add_argument("--paper-repeats", type=int, default=1, help="timed runs of the paper preset (slow on a CPU)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--profile", action="store_true", help="where each forward's CPU time goes")
    args = ap.parse_args()
    PROFILE = args.profile

    import torch

    src, tgt, what = load_pair(args.kitti)
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    print(f"pair: {what}; torch {torch.__version__}, {args.threads} CPU threads; devices: {', '.join(devices)}")
    header = f"{'preset':10s} {'method':18s} {'device':7s} {'points':>12s} {'prep s':>7s} {'forward s':>10s} " \
             f"{'(best)':>8s} {'cpu s':>7s} {'peak MB':>8s} {'ODE evals':>10s}"
    print(header + "\n" + "-" * len(header))
    ratios = []
    for preset in args.presets.split(","):
        overrides = {"preset": preset}
        if preset == "paper" and args.paper_points:
            overrides["max_points"] = str(args.paper_points)
        repeats = args.paper_repeats if preset == "paper" else args.repeats
        for device in devices:
            rows = measure(("posdiffnet", "posdiffnet-nodiff"), {**overrides, "device": device}, src, tgt, repeats,
                           warmup=repeats > 1, threads=args.threads)
            for name, r in rows.items():
                print(f"{preset:10s} {name:18s} {device:7s} {r['points']:>12s} {r['prep']:7.2f} {r['forward']:10.3f} "
                      f"{r['best']:8.3f} {r['cpu']:7.3f} {r['peak']:8.0f} {r['evals']:>10s}", flush=True)
                if r["profile"]:
                    print("    CPU s by part: " + ", ".join(f"{k} {v:.3f}" for k, v in r["profile"].items()))
            full, nodiff = rows["posdiffnet"], rows["posdiffnet-nodiff"]
            ratios.append((preset, device, full["best"] / nodiff["best"], full["cpu"] / nodiff["cpu"]))
    print("\nforward-time ratio posdiffnet / posdiffnet-nodiff, best times (paper, RTX A5000: 0.12 s / 0.11 s = 1.09):")
    for preset, device, ratio, cpu_ratio in ratios:
        print(f"  {preset:10s} {device:5s} wall {ratio:6.2f}   CPU time {cpu_ratio:6.2f}")


if __name__ == "__main__":
    main()
