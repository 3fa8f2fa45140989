"""What ``visionmesh up`` tells its user after a lossless run: the verdict over every camera.

Objects are counted per fused object, not per camera: a person handed over from camA to camB
has its ``new`` on camA and its ``end`` on camB, and is complete. What the monitor found wrong
with a service's state (the summary's ``problems``: a tracker checkpoint that was corrupt or of
an unknown version, a state folder that is full) makes the run incomplete too, however well it
counted afterwards: a lossless run never passes after a silent fresh start (#26).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _object_problems(summary: dict) -> list[str]:
    """Objects without an end: per fused object (the summary's ``objects``), or, from a monitor
    that wrote none, the events of every camera together (one object's ``new`` and ``end`` may
    be on two cameras)."""
    objects = summary.get("objects")
    if objects is None:
        cams = summary.get("cameras", {}).values()
        new = sum(c.get("events", {}).get("new", 0) for c in cams)
        end = sum(c.get("events", {}).get("end", 0) for c in cams)
        objects = {"new": new, "end": end, "without_end": new - end}
    open_objects = objects.get("without_end", objects.get("new", 0) - objects.get("end", 0))
    if open_objects > 0:
        return [f"{open_objects} objects without an end event"]
    if open_objects < 0:
        return [f"{-open_objects} more end events than new ones"]
    return []


def problems(summary: dict, camera_ids=()) -> list[str]:
    """Everything that makes a lossless run's ``summary`` incomplete ([] for a complete one)."""
    out = list(summary.get("problems", []))
    out += [f"{cam} is missing from the summary" for cam in camera_ids if cam not in summary.get("cameras", {})]
    for cam, c in summary.get("cameras", {}).items():
        lost = [f"{n} frames at the {stage} stage" for stage, n in c.get("lost", {}).items() if n]
        if lost:
            out.append(f"{cam} lost {', '.join(lost)}")
    return out + _object_problems(summary)


def verdict(s, summary_path: str, camera_ids=()) -> int:
    """Lossless: 0 only when every frame was detected and tracked, every object ended and no
    service's state was lost; otherwise 1, after saying what was wrong."""
    if s.flow != "lossless" or not summary_path:
        return 0
    try:
        summary = json.loads(Path(summary_path).read_text())
    except (OSError, ValueError):
        print("visionmesh up: the monitor wrote no summary", file=sys.stderr)
        return 1
    found = problems(summary, camera_ids)
    if found:
        print(f"visionmesh up: lossless run incomplete: {'; '.join(found)}", file=sys.stderr)
        return 1
    return 0
