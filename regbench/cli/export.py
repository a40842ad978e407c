"""``regbench export``: a consecutive-pair run's estimates chained into trajectories for evo and the KITTI devkit."""

from __future__ import annotations

from pathlib import Path

import click


@click.command()
@click.argument("run_dir", type=click.Path(path_type=Path))
@click.option("--format", "fmt", type=click.Choice(["kitti", "tum"]), default="kitti", show_default=True,
              help="kitti: 12 numbers (3x4 pose) per line; tum: timestamp tx ty tz qx qy qz qw (stamps: frames).")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder of the trajectory files [default: RUN_DIR/trajectories-FORMAT].")
def export(run_dir, fmt, out) -> None:
    """Chain the estimates of RUN_DIR (a run of consecutive pairs) into one trajectory per sequence, with the
    ground truth beside it, and print the KITTI odometry errors (100-800 m segments, as the devkit).

    \b
    regbench export runs/icp-kitti --format kitti
    evo_ape kitti runs/icp-kitti/trajectories-kitti/00_gt.txt runs/icp-kitti/trajectories-kitti/00_est.txt
    """
    from rich.console import Console
    from rich.table import Table

    from ..metrics.odometry import path_distances, segment_errors
    from ..runs.store import read_run
    from ..runs.trajectory import export_run, trajectories

    out = out or run_dir / f"trajectories-{fmt}"
    written = export_run(run_dir, out, fmt)
    _, df = read_run(run_dir)
    table = Table("sequence", "frames", "failed pairs", "path (m)", "segments", "t_err (%)", "r_err (deg/100 m)",
                  title="KITTI odometry errors (100-800 m segments, LiDAR frame)")
    for traj in trajectories(df):
        errors = segment_errors(traj.gt, traj.est)
        path_m = float(path_distances(traj.gt)[-1])
        table.add_row(traj.seq, f"{traj.frames[0]}-{traj.frames[-1]}", str(traj.failed), f"{path_m:.1f}",
                      str(len(errors)), f"{errors.trans_pct:.3f}" if len(errors) else "-",
                      f"{errors.rot_deg_per_100m:.4f}" if len(errors) else "-")
    Console().print(table)
    ext = "txt" if fmt == "kitti" else "tum"
    click.echo(f"{2 * len(written)} trajectory files written to {out}/", err=True)
    first = written[0]
    gt, est = out / first["gt"], out / first["est"]
    more = f" (one *_gt.{ext} / *_est.{ext} pair per sequence)" if len(written) > 1 else ""
    click.echo(f"compare with evo{more}:\n  evo_ape {fmt} {gt} {est}\n"
               f"  evo_rpe {fmt} {gt} {est} --delta 100 --delta_unit m", err=True)
