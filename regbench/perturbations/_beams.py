"""Beam geometry of a scan with the sensor at the origin: azimuth, elevation and the laser (ring) of each point."""

from __future__ import annotations

import numpy as np

from ..core import Cloud

BIN_DEG = 0.02  # elevation histogram bin: well below the closest beam spacing of current sensors (~0.1 deg)
MIN_SPACING_DEG = 0.1  # the Alpha Prime's densest beams are ~0.11 deg apart


def azimuth_deg(points: np.ndarray) -> np.ndarray:
    """(N,) horizontal angle in [0, 360) degrees, counter-clockwise from +x (forward) towards +y (left)."""
    return np.degrees(np.arctan2(points[:, 1], points[:, 0])) % 360.0


def elevation_deg(points: np.ndarray) -> np.ndarray:
    """(N,) angle above the horizontal plane, degrees."""
    return np.degrees(np.arctan2(points[:, 2], np.hypot(points[:, 0], points[:, 1])))


def rings(cloud: Cloud, beams: int = 0) -> tuple[np.ndarray, int, str]:
    """The laser of every point: (N,) ring ids in 0..R-1, the number of rings R, and where they came from.

    A ``ring`` attribute is used as it is. Otherwise each point goes to the nearest peak of the scan's elevation
    histogram (weighted by horizontal range, because far points have the sharpest elevations). That recovers the
    beams of a sensor whose lasers share one origin (the simulator, most current sensors); on KITTI's HDL-64E,
    whose lasers sit at different heights, near points blur between neighbours and some beams split in two, so
    pass ``beams`` (64 there) to keep only the most prominent peaks.

    Args:
        cloud: the scan.
        beams: the sensor's number of lasers if known, else 0 to find as many peaks as there are.
    """
    if "ring" in cloud.attrs:
        labels, ids = np.unique(np.asarray(cloud.attrs["ring"]), return_inverse=True)
        return ids.reshape(-1), len(labels), "attribute"
    if len(cloud) == 0:
        return np.zeros(0, dtype=np.int64), 0, "elevation"
    from scipy.signal import find_peaks

    el = elevation_deg(cloud.points.astype(np.float64))
    low = float(el.min()) - 2 * BIN_DEG  # a margin of empty bins, so that the outermost beams are peaks too
    index = ((el - low) / BIN_DEG).astype(np.int64)
    weight = np.minimum(np.hypot(cloud.points[:, 0], cloud.points[:, 1]), 40.0)
    hist = np.convolve(np.bincount(index, weights=weight, minlength=index.max() + 3), np.ones(3) / 3, mode="same")
    peaks, props = find_peaks(hist, distance=max(1, round(MIN_SPACING_DEG / BIN_DEG)), prominence=0.0)
    prominence = props["prominences"]
    strong = prominence > 0.3 * np.median(prominence)
    if beams > 0 and strong.sum() > beams:
        strong = np.zeros(len(peaks), dtype=bool)
        strong[np.argsort(prominence)[-beams:]] = True
    centres = low + (peaks[strong] + 0.5) * BIN_DEG
    return np.searchsorted((centres[1:] + centres[:-1]) / 2, el), len(centres), "elevation"
