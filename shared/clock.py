"""One clock for every camera on a host: a single monotonic-to-realtime mapping.

``CLOCK_MONOTONIC`` is one clock for every process of a boot; the wall clock is not steady (NTP
slews and steps it), so two cameras that each read ``time.time_ns()`` at capture can disagree
by what the wall clock did between their starts. The first camera of a boot fixes
``offset = realtime - monotonic`` and writes it, with the boot id, to ``mapping_path()``; every
camera of the same boot reads it, so the same instant gets the same stamp in every camera on
the host. When the wall clock has moved more than ``MAX_DRIFT_NS`` away from the mapping (a
step), whoever sees it first writes a new one, and the others take it up within
``REFRESH_S``. Across hosts the clocks must be synchronised (NTP, or PTP for sub-millisecond
fusion): see docs/time.md.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import threading
import time
from pathlib import Path

MAX_DRIFT_NS = 100_000_000
"""The wall clock moved this far from the mapping: renew it (a step, or a long slew: NTP slews
at most 0.5 ms per second), so host-clock stamps stay within this of `time.time_ns()`."""
REFRESH_S = 5.0
"""How often a clock reads the shared mapping again (another camera may have renewed it)."""
HOST_CLOCK = "host: monotonic→realtime"
"""``info["clock"]`` of a camera that stamps with this clock."""


def boot_id() -> str:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return ""


def mapping_path() -> Path:
    """``$VISIONMESH_CLOCK_FILE``, else the user's runtime folder, else the temp folder."""
    override = os.environ.get("VISIONMESH_CLOCK_FILE")
    if override:
        return Path(override)
    folder = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    return Path(folder) / f"visionmesh-clock-{os.getuid() if hasattr(os, 'getuid') else 0}.json"


class HostClock:
    """``now_ns()`` and ``at(monotonic_ns)``: realtime ns through the host's shared mapping."""

    def __init__(self, path: Path | None = None, *, wall=time.time_ns, monotonic=time.monotonic_ns):
        self.path = path or mapping_path()
        self._wall, self._monotonic = wall, monotonic
        self._boot = boot_id()
        self._lock = threading.Lock()
        self.offset_ns = 0
        self.renewals = 0
        """Mappings this clock wrote after the first (a step of the wall clock)."""
        self._read_at = -1e18
        self._refresh()

    def at(self, monotonic_ns: int) -> int:
        """The realtime stamp of a ``time.monotonic_ns()`` reading."""
        if (monotonic_ns - self._read_at) / 1e9 > REFRESH_S:
            self._refresh()
        return monotonic_ns + self.offset_ns

    def now_ns(self) -> int:
        return self.at(self._monotonic())

    def drift_ns(self) -> int:
        """How far the wall clock is now from the mapping (NTP's slew since it was made)."""
        mono = self._monotonic()
        return self._wall() - (mono + self.offset_ns)

    def _refresh(self) -> None:
        with self._lock:
            mono = self._monotonic()
            self._read_at = mono
            shared = self._load()
            if shared is not None and abs(self._wall() - (mono + shared)) <= MAX_DRIFT_NS:
                self.offset_ns = shared
                return
            self.offset_ns = self._wall() - self._monotonic()
            self.renewals += shared is not None
            self._store()

    def _load(self) -> int | None:
        try:
            saved = json.loads(self.path.read_text())
            if saved.get("boot") == self._boot and isinstance(saved.get("offset_ns"), int):
                return saved["offset_ns"]
        except (OSError, ValueError, AttributeError):
            pass
        return None

    def _store(self) -> None:
        """Atomically (a whole file or none), best effort: an unwritable folder leaves this
        clock with its own mapping, which is still steady."""
        with contextlib.suppress(OSError):
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}")
            tmp.write_text(json.dumps({"boot": self._boot, "offset_ns": self.offset_ns}))
            os.replace(tmp, self.path)


_shared: HostClock | None = None
_shared_lock = threading.Lock()


def host_clock() -> HostClock:
    """The process's HostClock (one mapping per host, read once per process)."""
    global _shared
    with _shared_lock:
        if _shared is None:
            _shared = HostClock()
        return _shared


def skew_ms(media_ns: int, host_ns: int) -> float:
    """``gauges["clock_skew_ms"]``: a frame's media time minus the host clock at its capture."""
    return (media_ns - host_ns) / 1e6
