"""How heavy a process is, read from /proc: its resident memory and which heavy native
libraries it has mapped. ``up`` is a supervisor and must stay light (issue #31: <= 60 MB, no
onnxruntime, OpenCV, numba or scipy); tests/up/test_light_supervisor.py checks it, and the
benchmarks print the row from :func:`footprint`."""

from __future__ import annotations

import re
from pathlib import Path

import msgspec

HEAVY = ("onnxruntime", "cv2", "numba", "llvmlite", "scipy", "numpy")
"""Packages whose native libraries a supervisor has no use for (numpy: only if unavoidable)."""
_PACKAGE_DIR = re.compile(r"/(?:site|dist)-packages/([A-Za-z0-9_.]+?)(?:[./]|$)")


class Footprint(msgspec.Struct, frozen=True):
    rss_mb: float
    """VmRSS of the process now."""
    peak_rss_mb: float
    """VmHWM: the most it ever held."""
    heavy: list[str]
    """The HEAVY packages with a file mapped into it."""


def footprint(pid: int) -> Footprint:
    """``pid``'s memory and heavy packages, from /proc/<pid>/status and maps (Linux)."""
    status = Path(f"/proc/{pid}/status").read_text()
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    maps = Path(f"/proc/{pid}/maps").read_text()
    packages = {m.group(1).lower() for m in _PACKAGE_DIR.finditer(maps)}
    heavy = sorted(name for name in HEAVY if any(p == name or p.startswith(name + ".") for p in packages))
    return Footprint(_kb(fields.get("VmRSS", "0")) / 1024, _kb(fields.get("VmHWM", "0")) / 1024, heavy)


def _kb(value: str) -> float:
    return float(value.split()[0]) if value.split() else 0.0
