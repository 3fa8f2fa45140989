"""What a failed or refused read costs a camera, apart from its read loop.

- ``rejected(exc)``: input the source's validation boundary refused (``Rejected``): counted as
  ``rejected.<edge>.<reason>``, logged at a limited rate; the camera reads the next one at once.
- ``mirror()``: the source's own count of what it refused on the side (depth, camera_info,
  recording chunks) copied into the Status counters.
- ``failed(exc)``: any other ``SourceError``: counted as ``source_errors`` with the last one in
  ``info["last_error"]``; a stream or webcam is reopened after a delay that doubles up to
  ``reconnect_max_s``; a corrupt file puts the camera in ``error`` and ends the reading.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from services.sources.rejects import Rejected
from services.sources.source import SourceError, VideoSource, backoff_delays


class ReadFaults:
    def __init__(self, svc, source, reconnect_max_s: float, sleep_until: Callable[[float], bool]):
        """``svc``: the camera's Service (counters, info, warn, state); ``sleep_until(deadline)``
        sleeps until a monotonic deadline and says whether the camera was stopped meanwhile."""
        self.svc = svc
        self.source = source
        self.reconnect_max_s = reconnect_max_s
        self.sleep_until = sleep_until
        self._backoff = backoff_delays(0.5, reconnect_max_s)

    def start(self) -> None:
        """A new read: the reconnect delays start from the shortest again."""
        self._backoff = backoff_delays(0.5, self.reconnect_max_s)

    def rejected(self, exc: Rejected) -> None:
        self.svc.counters[exc.counter] += 1
        self.svc.warn.warning(exc.counter, str(exc))
        self.mirror()

    def mirror(self) -> None:
        side = getattr(self.source, "rejects", None)
        if side is not None:
            self.svc.counters.update(side.counts)

    def failed(self, exc: SourceError) -> bool:
        """Count a failed read and recover what can be: True when reading must end (stopped
        while waiting to reconnect, or a corrupt file, which stays corrupt: no spinning)."""
        src = self.source
        self.svc.counters["source_errors"] += 1
        self.svc.info["last_error"] = str(exc)
        self.svc.warn.warning("source", f"source error: {exc}")
        if isinstance(src, VideoSource) and src.kind in ("stream", "webcam"):
            if self.sleep_until(time.monotonic() + next(self._backoff)):
                return True
            try:
                src.reopen()
                self.svc.counters["reconnects"] += 1
                self.start()
            except SourceError as again:
                self.svc.info["last_error"] = str(again)
        elif src.info.kind == "file":
            self.svc.state = "error"
            return True
        return False
