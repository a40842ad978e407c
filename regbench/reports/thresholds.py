"""Registration-recall thresholds of a report: named presets, or custom ones (``rte=0.3,rre=2``).

| preset | RTE below | RRE below | where it comes from |
| --- | --- | --- | --- |
| ``geotransformer`` | 2 m | 5 deg | GeoTransformer's KITTI 10 m pairs; the PosDiffNet evaluation script |
| ``mac`` | 0.6 m | 5 deg | MAC's KITTI table (DGR's KITTI criterion) |
| ``consecutive`` | 0.3 m | 2 deg | regbench's own, for consecutive-frame splits (``docs/reports.md``) |

On consecutive frames at 10 Hz the motion is about 1 m, under the 2 m of the 10 m presets: the identity then
scores near 100 % there, and RR tells no method apart. ``consecutive`` asks for a third of that motion and 2 deg;
no published recall threshold for consecutive LiDAR scans was found to cite, so it is stated as ours, and every
recall table prints the identity's recall beside the rows, as the floor.

This module imports nothing heavy.
"""

from __future__ import annotations

from ..errors import RegbenchError
from ..metrics.pose_error import THRESHOLD_PRESETS, Thresholds

PRESETS: dict[str, Thresholds] = {**THRESHOLD_PRESETS, "consecutive": Thresholds(2.0, 0.3, "consecutive")}


def parse_thresholds(text: str) -> Thresholds:
    """A preset name, or ``rte=METRES,rre=DEGREES`` (either order; both needed)."""
    text = str(text).strip()
    if text in PRESETS:
        return PRESETS[text]
    if "=" not in text:
        raise RegbenchError(f"--thresholds is a preset ({', '.join(PRESETS)}) or rte=METRES,rre=DEGREES "
                            f"(e.g. rte=0.3,rre=2); got {text!r}")
    values = {}
    for part in text.split(","):
        key, _, value = part.partition("=")
        key = key.strip().lower()
        if key not in ("rte", "rre"):
            raise RegbenchError(f"--thresholds knows rte (metres) and rre (degrees), got {key!r} in {text!r}")
        try:
            number = float(value)
        except ValueError:
            raise RegbenchError(f"--thresholds {key} must be a number, got {value.strip()!r}") from None
        if not number > 0 or number != number or number == float("inf"):
            raise RegbenchError(f"--thresholds {key} must be a positive finite number, got {value.strip()!r}")
        values[key] = number
    if set(values) != {"rte", "rre"}:
        raise RegbenchError(f"--thresholds needs both rte and rre (e.g. rte=0.3,rre=2); got {text!r}")
    return Thresholds(values["rre"], values["rte"], f"custom rte={values['rte']:g} m, rre={values['rre']:g} deg")
