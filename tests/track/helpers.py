"""How the tests run ``visionmesh track``: as a real process, as a user runs it."""

from __future__ import annotations

from pathlib import Path

from shared.procs import visionmesh

REPO = Path(__file__).resolve().parents[2]
"""Where the processes run: ``-m services...`` finds the package there."""


def track_argv(*args: str) -> list[str]:
    return visionmesh("track", *args)
