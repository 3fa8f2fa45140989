"""What ``visionmesh up`` shows its user while it runs: a status line from the monitor's stats.

On a terminal the status is a block at the bottom, one line per camera, redrawn in place each
second; the children's log lines (relayed through ``up``) and ``up``'s own are written above it.
Elsewhere (a pipe, a log file) it is one line a second, as before, except that "waiting for the
monitor..." is said once rather than every second.
"""

from __future__ import annotations

import logging
import shutil
import sys
import threading
from typing import TextIO

WAITING = "waiting for the monitor..."


def camera_lines(stats: dict) -> list[str]:
    """One line per camera of the monitor's stats."""
    lines = []
    for cam, c in sorted(stats.get("cameras", {}).items()):
        st = c.get("stages", {})
        fps = "/".join(f"{st.get(k, {}).get('fps', 0):.1f}" for k in ("frame", "detections", "tracks"))
        lat = c.get("latency_ms", {}).get("tracks", {}) or c.get("latency_ms", {}).get("detections", {})
        unique = ", ".join(f"{k}={v}" for k, v in sorted(c.get("unique", {}).items())) or "-"
        since = ", ".join(f"{k}={v}" for k, v in sorted(c.get("unique_since_start", {}).items()))
        lines.append(
            f"{cam}: fps cam/det/trk {fps} | e2e p50 {lat.get('p50', 0):.0f} ms"
            f" p95 {lat.get('p95', 0):.0f} ms | tracks {c.get('active_tracks', 0)}"
            f" | unique this run {unique}" + (f" (since start {since})" if since and since != unique else "")
        )
    return lines


def status_line(stats: dict) -> str:
    return "  ".join(camera_lines(stats)) or WAITING


def starting_text(starting: dict[str, str]) -> str:
    """``tracker starting: warming the tracker, ...`` for the children that say they are starting."""
    return ", ".join(f"{name} starting: {phrase}" for name, phrase in sorted(starting.items()) if phrase)


class StatusDisplay:
    """One status line a second on ``out`` (not a terminal)."""

    relays_output = False
    """Whether the children's output should come through :meth:`log` (a terminal's block)."""

    def __init__(self, out: TextIO | None = None):
        self.out = out or sys.stdout
        self._last = ""

    def show(self, stats: dict, waiting: dict[str, str], starting: dict[str, str]) -> None:
        line = status_line(stats)
        busy = [w for w in waiting.values() if w]
        line = f"waiting for {busy[0]}... {line}" if busy else line
        starts = starting_text(starting)
        line = f"{line} | {starts}" if starts else line
        if line == self._last and line.startswith(WAITING):
            return  # said once is enough
        self._last = line
        print(line, file=self.out, flush=True)

    def log(self, line: str) -> None:
        print(line, file=self.out, flush=True)

    def close(self) -> None:
        pass


class TerminalStatus(StatusDisplay):
    """The status as a block at the bottom of a terminal, redrawn in place; lines written with
    :meth:`log` (the children's logs, up's own) go above it."""

    relays_output = True

    def __init__(self, out: TextIO | None = None):
        super().__init__(out)
        self._lock = threading.Lock()
        self._block: list[str] = []
        self._drawn = 0

    def show(self, stats: dict, waiting: dict[str, str], starting: dict[str, str]) -> None:
        block = camera_lines(stats) or [WAITING]
        busy = sorted({w for w in waiting.values() if w})
        block += [f"waiting for {w}..." for w in busy]
        starts = starting_text(starting)
        block += [starts] if starts else []
        with self._lock:
            self._block = block
            self._redraw()

    def log(self, line: str) -> None:
        with self._lock:
            self._clear()
            self.out.write(line.rstrip("\n") + "\n")
            self._draw()

    def close(self) -> None:
        with self._lock:
            if self._block == [WAITING]:  # the monitor has gone with the run: nothing to keep
                self._clear()
            self.out.flush()

    def _clear(self) -> None:
        if self._drawn:
            self.out.write(f"\x1b[{self._drawn}F\x1b[J")  # to the block's first line; erase down
            self._drawn = 0

    def _draw(self) -> None:
        width = max(20, shutil.get_terminal_size().columns - 1)
        for line in self._block:
            self.out.write(line[:width] + "\n")  # one screen line each, so the block can be erased
        self._drawn = len(self._block)
        self.out.flush()

    def _redraw(self) -> None:
        self._clear()
        self._draw()


class _ToDisplay(logging.Handler):
    def __init__(self, display: StatusDisplay):
        super().__init__()
        self.display = display

    def emit(self, record: logging.LogRecord) -> None:
        self.display.log(self.format(record))


def route_logging(display: StatusDisplay) -> None:
    """``up``'s own log lines through ``display`` (above the terminal's block), as formatted now."""
    root = logging.getLogger()
    handler = _ToDisplay(display)
    handler.setFormatter(root.handlers[0].formatter if root.handlers else None)
    root.handlers = [handler]


def display_for(out: TextIO) -> StatusDisplay:
    """A terminal block on a TTY, plain lines elsewhere."""
    return TerminalStatus(out) if out.isatty() else StatusDisplay(out)
