"""What ``visionmesh up`` shows its user while it runs: the status line from the monitor's stats."""

from __future__ import annotations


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


class StatusDisplay:
    """Where the status line goes: one line a second on stdout."""

    def __init__(self, out=None):
        import sys

        self.out = out or sys.stdout

    def show(self, stats: dict, waiting: dict[str, str], starting: dict[str, str]) -> None:
        line = status_line(stats)
        busy = [w for w in waiting.values() if w]
        print(f"waiting for {busy[0]}... {line}" if busy else line, file=self.out, flush=True)

    def close(self) -> None:
        pass
