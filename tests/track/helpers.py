"""How the tests run ``visionmesh track``: as a real process, through the registry once it
names ``track``, else through its module (services/track/cli.py parses its own flags)."""

from __future__ import annotations

import sys
from pathlib import Path

from shared import registry
from shared.procs import visionmesh

REPO = Path(__file__).resolve().parents[2]
"""Where the processes run: ``-m services...`` finds the package there."""


def track_argv(*args: str) -> list[str]:
    if "track" in registry.BY_NAME:
        return visionmesh("track", *args)
    return [sys.executable, "-m", "services.track.cli", *args]
