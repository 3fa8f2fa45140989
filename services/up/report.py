"""What ``visionmesh up`` tells its user while and after it runs: the status line from the
monitor's stats, and the lossless verdict over every camera."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def status_line(stats: dict) -> str:
    parts = []
    for cam, c in sorted(stats.get("cameras", {}).items()):
        st = c.get("stages", {})
        fps = "/".join(f"{st.get(k, {}).get('fps', 0):.1f}" for k in ("frame", "detections", "tracks"))
        lat = c.get("latency_ms", {}).get("tracks", {}) or c.get("latency_ms", {}).get("detections", {})
        unique = ", ".join(f"{k}={v}" for k, v in sorted(c.get("unique", {}).items())) or "-"
        since = ", ".join(f"{k}={v}" for k, v in sorted(c.get("unique_since_start", {}).items()))
        parts.append(
            f"{cam}: fps cam/det/trk {fps} | e2e p50 {lat.get('p50', 0):.0f} ms"
            f" p95 {lat.get('p95', 0):.0f} ms | tracks {c.get('active_tracks', 0)}"
            f" | unique this run {unique}" + (f" (since start {since})" if since and since != unique else "")
        )
    return "  ".join(parts) or "waiting for the monitor..."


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
