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


def totals(services: list[dict]) -> dict[str, dict[str, int]]:
    """Every detector instance's counts (``services``: the stats document's entries), summed by
    camera (``ALL_CAMERAS``: a total not split by camera)."""
    out: dict[str, dict[str, int]] = {}
    for entry in services:
        if entry.get("service") != "detector":
            continue
        for quantity, by_camera in detector_counts(entry.get("counters", {})).items():
            into = out.setdefault(quantity, {})
            for camera, n in by_camera.items():
                into[camera] = into.get(camera, 0) + n
    return out


def camera_split(camera_id: str, cam: dict, detectors: dict[str, dict[str, int]], only_camera: bool) -> dict:
    """A camera's three counts and what is lost beyond them, from its stats entry ``cam`` and
    the detectors' ``totals`` (a total not split by camera is this camera's only when it is the
    only one). The monitor's own counts win where they are more (a restarted detector)."""

    def told(quantity: str) -> int:
        by_camera = detectors.get(quantity, {})
        return by_camera.get(camera_id, by_camera.get(ALL_CAMERAS, 0) if only_camera else 0)

    gate_skipped = max(told("frames_gate_skipped"), cam.get("frames_skipped", 0))
    dropped = told("frames_dropped")
    seen = cam.get("stages", {}).get("detections", {}).get("frames", 0)  # the gate's skips not counted
    tracked = cam.get("frames_tracked", 0)
    frames_in = cam.get("frames_in", 0)
    # A frame inferred twice (a replica's work redone after a kill) is one frame detected.
    inferred = min(told("frames_detected"), max(0, frames_in - gate_skipped))
    # The tracker tracks the gate's skipped frames too: what it tracked beyond them was inferred.
    detected = max(seen, inferred, tracked - gate_skipped)
    return {
        "frames_detected": detected,
        "frames_gate_skipped": gate_skipped,
        "frames_dropped": dropped,
        "lost": {
            **cam.get("lost", {}),
            "detections": max(0, frames_in - detected - gate_skipped - dropped),
            "tracks": max(0, detected + gate_skipped - tracked),
        },
    }
