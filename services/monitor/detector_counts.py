"""A detector's three frame counts, read from its Status counters. Pure.

The counts stay separate (the team's names): ``frames_detected`` (inferred), ``frames_gate_skipped``
(the motion gate said nothing moved) and ``frames_dropped`` (live flow replaced a stale frame by a
newer one). Each may come per camera (``<name>.<camera>``) or as one total for the instance;
where both are there the per-camera ones are used, so nothing is counted twice. Detectors
from before the split said ``frames_skipped.<camera>`` for the gate's skips and ``frames_skipped``
for the live flow's drops: read as those.
"""

from __future__ import annotations

from collections.abc import Mapping

QUANTITIES = ("frames_detected", "frames_gate_skipped", "frames_dropped")
LEGACY_PER_CAMERA = {"frames_gate_skipped": "frames_skipped"}
"""An older detector's per-camera name of a count."""
LEGACY_TOTAL = {"frames_dropped": "frames_skipped"}
"""An older detector's instance-wide name of a count."""
ALL_CAMERAS = ""
"""The camera of an instance-wide total (a Prometheus label value that is left empty)."""


def detector_counts(counters: Mapping[str, int]) -> dict[str, dict[str, int]]:
    """Each quantity's values by camera (``ALL_CAMERAS`` for a total not split by camera);
    a quantity the detector does not report is absent."""
    out: dict[str, dict[str, int]] = {}
    for quantity in QUANTITIES:
        by_camera = _per_camera(counters, quantity) or _per_camera(counters, LEGACY_PER_CAMERA.get(quantity, ""))
        if not by_camera:
            total = counters.get(quantity, counters.get(LEGACY_TOTAL.get(quantity, ""), None))
            by_camera = {ALL_CAMERAS: int(total)} if total is not None else {}
        if by_camera:
            out[quantity] = by_camera
    return out


def _per_camera(counters: Mapping[str, int], name: str) -> dict[str, int]:
    if not name:
        return {}
    prefix = name + "."
    return {key[len(prefix) :]: int(value) for key, value in counters.items() if key.startswith(prefix)}


def skipped(counts: dict[str, dict[str, int]]) -> dict[str, int]:
    """Frames not inferred, by camera: the gate's skips and the live flow's drops together."""
    out: dict[str, int] = {}
    for quantity in ("frames_gate_skipped", "frames_dropped"):
        for camera, n in counts.get(quantity, {}).items():
            out[camera] = out.get(camera, 0) + n
    return out
