"""What ``visionmesh up`` tells its user after a lossless run: the verdict over every camera."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def verdict(s, summary_path: str, camera_ids: list[str] = ()) -> int:
    """Lossless: 0 only when every frame was detected and tracked and every object ended;
    otherwise 1, after saying what was lost."""
    if s.flow != "lossless" or not summary_path:
        return 0
    try:
        summary = json.loads(Path(summary_path).read_text())
    except (OSError, ValueError):
        print("visionmesh up: the monitor wrote no summary", file=sys.stderr)
        return 1
    problems = [f"{cam} is missing from the summary" for cam in camera_ids if cam not in summary.get("cameras", {})]
    for cam, c in summary.get("cameras", {}).items():
        lost = [f"{n} frames at the {stage} stage" for stage, n in c.get("lost", {}).items() if n]
        if lost:
            problems.append(f"{cam} lost {', '.join(lost)}")
        open_tracks = c.get("events", {}).get("new", 0) - c.get("events", {}).get("end", 0)
        if open_tracks:
            problems.append(f"{cam} has {open_tracks} tracks without an end event")
    if problems:
        print(f"visionmesh up: lossless run incomplete: {'; '.join(problems)}", file=sys.stderr)
        return 1
    return 0
