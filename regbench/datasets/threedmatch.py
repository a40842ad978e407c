"""3DMatch / 3DLoMatch: the indoor geometric-registration benchmark (fragments + gt.log / gt.info).

    ROOT/<scene>/cloud_bin_<k>.ply               fragments (the 3DMatch geometric-registration download)
    ROOT/<scene>-evaluation/gt.log, gt.info      3DMatch ground truth (same download)
    ROOT/3DMatch/<scene>/gt.log, gt.info         3DMatch ground truth as Predator's benchmark folder has it
    ROOT/3DLoMatch/<scene>/gt.log, gt.info       3DLoMatch ground truth (Predator's benchmark folder)

``gt.log`` holds, per pair, a line ``i j n_fragments`` and the 4x4 transform that maps fragment j into the frame
of fragment i (the toolbox registers fragment 2 onto fragment 1), so target = i, source = j. ``gt.info`` holds,
per pair, ``i j n`` and the 6x6 matrix Sigma of the recall criterion (``regbench.metrics.indoor``). The benchmark
evaluates only pairs with j - i > 1; ``skip_consecutive`` (default) keeps that. Fragments have no poses of their
own: the pairs come from gt.log (protocol ``listed``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..core import Cloud
from ..errors import ConfigError, DataError, DataWarning
from .base import DiskDataset
from .generic import read_point_file
from .pairlist import PairEntry
from .roots import CheckReport
from .textfile import read_lines
from .validate import check_pose

BENCHMARKS = ("3DMatch", "3DLoMatch")
TEST_SCENES = (
    "7-scenes-redkitchen", "sun3d-home_at-home_at_scan1_2013_jan_1", "sun3d-home_md-home_md_scan9_2012_sep_30",
    "sun3d-hotel_uc-scan3", "sun3d-hotel_umd-maryland_hotel1", "sun3d-hotel_umd-maryland_hotel3",
    "sun3d-mit_76_studyroom-76-1studyroom2", "sun3d-mit_lab_hj-lab_hj_tea_nov_2_2012_scan1_erika",
)
LAYOUT = """expected 3DMatch layout:
  ROOT/<scene>/cloud_bin_<k>.ply              (fragments)
  ROOT/<scene>-evaluation/gt.log, gt.info     (3DMatch ground truth)  or  ROOT/3DMatch/<scene>/gt.log, gt.info
  ROOT/3DLoMatch/<scene>/gt.log, gt.info      (3DLoMatch ground truth)"""


def _blocks(path: Path, rows: int) -> list[tuple[int, int, int, np.ndarray]]:
    """(i, j, n, matrix) blocks of a Redwood-format file: a header line then ``rows`` lines of numbers."""
    lines = [line for line in read_lines(path, "ground-truth", LAYOUT) if line.strip()]
    if len(lines) % (rows + 1):
        raise DataError(f"corrupt ground-truth file {path}: {len(lines)} lines is not a multiple of {rows + 1} "
                        f"(a header and {rows} matrix rows per pair)")
    out = []
    for start in range(0, len(lines), rows + 1):
        try:
            header = lines[start].split()
            if len(header) < 3:
                raise ValueError(f"expected a header line 'i j n', got {lines[start].strip()!r}")
            i, j, n = (int(v) for v in header[:3])
            if not (0 <= i < n and 0 <= j < n and i != j):
                raise ValueError(f"pair {i} {j} of {n} fragments: indices must be distinct, in [0, {n})")
            values = [[float(v) for v in line.split()] for line in lines[start + 1:start + 1 + rows]]
            if any(len(row) != rows for row in values) or not np.isfinite(values).all():
                raise ValueError(f"expected a finite {rows}x{rows} matrix after the header line")
            M = np.array(values)
        except ValueError as exc:
            raise DataError(f"corrupt ground-truth file {path}:{start + 1}: {exc}") from None
        out.append((i, j, n, M))
    return out


def read_gt_log(path: Path) -> list[tuple[int, int, int, np.ndarray]]:
    """(i, j, n_fragments, T maps fragment j into fragment i) per pair."""
    blocks = _blocks(path, 4)
    for k, (i, j, _, T) in enumerate(blocks):  # the toolbox prints its matrices with 8 digits: 1e-3 is generous
        check_pose(T, f"corrupt ground-truth file {path}:{5 * k + 1}", f"transform of pair {i} {j}", tol=1e-3)
    seen: set[tuple[int, int]] = set()
    for k, (i, j, _, _) in enumerate(blocks):
        if (i, j) in seen:
            raise DataError(f"corrupt ground-truth file {path}:{5 * k + 1}: pair {i} {j} is listed twice")
        seen.add((i, j))
    return blocks


def read_gt_info(path: Path) -> dict[tuple[int, int], np.ndarray]:
    """(i, j) -> the 6x6 matrix Sigma of the pair."""
    return {(i, j): M for i, j, _, M in _blocks(path, 6)}


def write_gt(path: Path, blocks: list[tuple[int, int, int, np.ndarray]]) -> None:
    """Write gt.log (4x4 blocks) or gt.info (6x6 blocks) in the toolbox's tab-separated format."""
    lines = []
    for i, j, n, M in blocks:
        lines.append(f"{i}\t{j}\t{n}")
        lines.extend("\t".join(f"{v:.12e}" for v in row) for row in np.asarray(M))
    Path(path).write_text("\n".join(lines) + "\n")


@dataclass(frozen=True)
class ThreeDMatchParams:
    """benchmark: which ground truth (3DMatch, or the low-overlap 3DLoMatch); scenes: empty = every scene with
    ground truth; skip_consecutive: drop pairs j - i <= 1, which the benchmark does not evaluate;
    missing_fragments: a gt.log pair whose fragment file is absent is ``miss`` (kept, not read, scored as a
    failure: the recall keeps the published denominator, as GeoTransformer counts it) or ``drop`` (left out)."""

    benchmark: Literal["3DMatch", "3DLoMatch"] = "3DMatch"
    scenes: tuple[str, ...] = ()
    skip_consecutive: bool = True
    missing_fragments: Literal["miss", "drop"] = "miss"

    def __post_init__(self) -> None:
        if self.missing_fragments not in ("miss", "drop"):
            raise ConfigError(f"3dmatch: missing_fragments must be 'miss' or 'drop', got {self.missing_fragments!r}")


class ThreeDMatchDataset(DiskDataset):
    """Indoor RGB-D fragments (3DMatch test scenes) with the benchmark's pairs and covariances."""

    name = "3dmatch"
    description = "3DMatch / 3DLoMatch fragments (cloud_bin_K.ply) with gt.log / gt.info"
    Config = ThreeDMatchParams
    gt_provenance = "official (gt.log)"
    scan_reader = "open3d"
    layout = LAYOUT
    label = "3DMatch"

    def __init__(self, params: Any = None, data_root: Path | None = None):
        super().__init__(params, data_root)
        self._gt: dict[str, tuple[list, dict]] = {}

    def gt_dir(self, scene: str) -> Path:
        candidates = [self.root / self.params.benchmark / scene]
        if self.params.benchmark == "3DMatch":
            candidates.append(self.root / f"{scene}-evaluation")
        for c in candidates:
            if (c / "gt.log").is_file():
                return c
        raise DataError(f"no {self.params.benchmark} ground truth for scene {scene!r}: looked for "
                        f"{' and '.join(str(c / 'gt.log') for c in candidates)}\n{LAYOUT}")

    def sequences(self) -> list[str]:
        if self.params.scenes:
            return list(self.params.scenes)
        bench = self.root / self.params.benchmark
        found = {p.name for p in bench.iterdir() if (p / "gt.log").is_file()} if bench.is_dir() else set()
        if self.params.benchmark == "3DMatch":
            found |= {p.name[:-len("-evaluation")] for p in self.root.glob("*-evaluation") if (p / "gt.log").is_file()}
        if not found:
            raise DataError(f"no {self.params.benchmark} scene with a gt.log under {self.root}\n{LAYOUT}")
        return sorted(found)

    def frame_ids(self, seq: str) -> list[int]:
        folder = self.root / seq
        if not folder.is_dir():
            raise DataError(f"missing fragment folder {folder}\n{LAYOUT}")
        return sorted(int(p.stem.rpartition("_")[2]) for p in folder.glob("cloud_bin_*.ply")
                      if p.stem.rpartition("_")[2].isdigit())

    def poses(self, seq: str) -> np.ndarray:
        raise DataError("3DMatch fragments have no poses of their own; the pairs come from gt.log: "
                        "use protocol 'listed'")

    def track(self, seq: str, require_scans: bool = True):
        return self.poses(seq)

    def _ground_truth(self, scene: str) -> tuple[list, dict]:
        if scene not in self._gt:
            folder = self.gt_dir(scene)
            log = read_gt_log(folder / "gt.log")
            info = read_gt_info(folder / "gt.info") if (folder / "gt.info").is_file() else {}
            self._gt[scene] = (log, info)
        return self._gt[scene]

    def listed_pairs(self, seq: str) -> list[PairEntry]:
        log, _ = self._ground_truth(seq)
        present = set(self.frame_ids(seq))
        out, missing = [], 0
        for i, j, _, T in log:
            if self.params.skip_consecutive and j - i <= 1:
                continue
            absent = [k for k in (i, j) if k not in present]
            if absent:
                missing += 1
                if self.params.missing_fragments == "drop":
                    continue
                info = {"missing": f"fragment {' and '.join(f'cloud_bin_{k}.ply' for k in absent)} is missing"}
                out.append(PairEntry(seq, i, j, T, self.gt_provenance, info))
                continue
            out.append(PairEntry(seq, i, j, T, self.gt_provenance))
        if missing:
            how = ("skipped (-s missing_fragments=drop)" if self.params.missing_fragments == "drop"
                   else "counted as misses")
            warnings.warn(f"scene {seq}: {missing} gt.log pair(s) name fragments that are missing; {how}",
                          DataWarning, stacklevel=2)
        return out

    def covariance(self, seq: str, target: int, source: int) -> np.ndarray:
        """The 6x6 Sigma of pair (target, source) from gt.info."""
        _, info = self._ground_truth(seq)
        if (target, source) not in info:
            raise DataError(f"{self.gt_dir(seq) / 'gt.info'} has no entry for pair {target} {source}")
        return info[(target, source)]

    def scan_path(self, seq: str, frame: int) -> Path:
        return self.root / seq / f"cloud_bin_{frame}.ply"

    def load(self, seq: str, frame: int) -> Cloud:
        return read_point_file(self.scan_path(seq, frame))

    @classmethod
    def check_folder(cls, report: CheckReport) -> None:
        """Per benchmark and scene: fragments, gt.log pairs and whether gt.info matches them."""
        for bench in BENCHMARKS:
            ds = cls(ThreeDMatchParams(benchmark=bench), data_root=report.root)
            try:
                scenes = ds.sequences()
            except DataError:
                report.rows.append({"sequence": f"({bench})", "scans": 0, "poses": 0, "paired": 0,
                                    "notes": ["no ground truth"]})
                continue
            for scene in scenes:
                row = {"sequence": f"{bench}/{scene}", "scans": 0, "poses": 0, "paired": 0, "notes": []}
                report.rows.append(row)
                try:
                    frames = set(ds.frame_ids(scene))
                    row["scans"] = len(frames)
                    log, info = ds._ground_truth(scene)
                    row["poses"] = len(log)
                    row["paired"] = sum(1 for i, j, _, _ in log if i in frames and j in frames)
                    if row["paired"] < len(log):
                        report.problems.append(f"{bench}/{scene}: {len(log) - row['paired']} gt.log pair(s) name "
                                               f"missing fragments")
                    if not info:
                        report.problems.append(f"{bench}/{scene}: no gt.info (needed for registration recall)")
                    elif len(info) != len(log):
                        report.problems.append(f"{bench}/{scene}: gt.log has {len(log)} pairs, gt.info {len(info)}")
                    row["notes"].append("poses column = gt.log pairs")
                except DataError as exc:
                    report.problems.append(f"{bench}/{scene}: {str(exc).splitlines()[0]}")
        if not any(row["scans"] or row["poses"] for row in report.rows):
            report.problems.append(f"no 3DMatch fragments or ground truth under {report.root}")
