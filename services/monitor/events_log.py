"""The events log on disk: JSON Lines, rotated, each event written exactly once.

Each tracker run numbers its events 0, 1, 2... (``TrackEvent.tracker`` names the run), and
events reach the log in that order: the monitor backfills from the tracker's history before it
handles live events. So the highest id written per run is all the state needed: on start it is
read back from the log, the history is asked for what came after it, and a monitor restart
neither loses nor repeats an event.

While ``visionmesh record`` runs, each event also says where it is in the recording:
``"recording": {"file": ..., "offset_s": ...}`` (``RecordingPointer``).
"""

from __future__ import annotations

import base64
import json
import logging
import logging.handlers
import time
from collections.abc import Callable
from pathlib import Path

from services.monitor.limits import BoundedMap
from shared import messages as m


class EventsLog:
    """The JSON Lines events log: rotated at ``max_bytes``, each event (per tracker run and id)
    written once, across restarts too."""

    MAX_RUNS = 10_000
    """Tracker runs remembered, the least recently written forgotten first (an event of a run
    forgotten that long ago would be written again)."""

    def __init__(
        self,
        path: str | Path,
        max_bytes: int = 10 * 1024 * 1024,
        backups: int = 5,
        clip_link: Callable[[m.TrackEvent | m.ZoneEvent], str] | None = None,
    ):
        """``clip_link(event)``: the link of the event's clip (``--clips``), kept as ``"clip"``."""
        self.path = Path(path)
        self.clip_link = clip_link
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.last_id: dict[str, int] = {}
        self.evicted = 0  # tracker runs forgotten (MAX_RUNS)
        for f in sorted(self.path.parent.glob(self.path.name + "*")):
            self._read_back(f)
        # The stdlib's rotating handler does the rotation; we only give it lines.
        self._handler = logging.handlers.RotatingFileHandler(
            self.path, maxBytes=max_bytes, backupCount=backups, encoding="utf-8"
        )
        self._handler.setFormatter(logging.Formatter("%(message)s"))

    def _read_back(self, path: Path) -> None:
        try:
            lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
        except OSError:
            return
        for line in lines:
            try:
                ev = json.loads(line)
                self._remember(ev["tracker"], int(ev["event_id"]))
            except (ValueError, KeyError, TypeError):
                continue  # a line torn by a crash mid-write

    def _remember(self, tracker: str, event_id: int) -> None:
        self.last_id[tracker] = max(self.last_id.pop(tracker, -1), event_id)  # now the newest
        if len(self.last_id) > self.MAX_RUNS:  # invented tracker runs must not grow it for ever
            del self.last_id[next(iter(self.last_id))]
            self.evicted += 1

    def write(self, event: m.TrackEvent, recording: dict | None = None) -> bool:
        """Append ``event`` unless it is already in the log; True if written. ``recording``: where
        it is in a running recording (``RecordingPointer.pointer``), kept as ``"recording"``."""
        if event.event_id <= self.last_id.get(event.tracker, -1):
            return False
        record = m.to_builtins(event, summarize_data=False)
        if recording is not None:
            record["recording"] = recording
        if self.clip_link is not None:
            record["clip"] = self.clip_link(event)
        record["thumbnail_jpeg"] = base64.b64encode(event.thumbnail_jpeg).decode() if event.thumbnail_jpeg else ""
        self._emit(record)
        self._remember(event.tracker, event.event_id)
        return True

    def write_zone(self, event: m.ZoneEvent, recording: dict | None = None) -> None:
        """Append a zone event as a record of its own (``"record": "zone"``: an object entering,
        leaving or loitering in a zone, or crossing a line). The monitor counts each once; it has
        no event id, so a monitor restart does not read these back (the tracker sends none again)."""
        record = {"record": "zone", **m.to_builtins(event)}
        if recording is not None:
            record["recording"] = recording
        if self.clip_link is not None:
            record["clip"] = self.clip_link(event)
        self._emit(record)

    def _emit(self, record: dict) -> None:
        self._handler.emit(
            logging.makeLogRecord(
                {"msg": json.dumps(record, separators=(",", ":")), "levelno": logging.INFO, "levelname": "INFO"}
            )
        )
        self._handler.flush()

    def close(self) -> None:
        """Close the log file."""
        self._handler.close()


class RecordingPointer:
    """The running recorders, from their heartbeats: a recorder's Status (service ``tool``) has
    ``output`` (its current file, absolute) and ``output_start_ns`` (the log time of the file's
    first message: 0 s on a player's timeline) in its info."""

    STALE_S = 3.0
    """A recorder not heard from for this long is taken to have stopped."""
    MAX_RECORDERS = 64
    """Recorders followed at once; the least recently heard one goes first (``recorders.evicted``)."""

    def __init__(self):
        # instance -> file, start, seen
        self.recorders: BoundedMap[str, tuple[str, int, float]] = BoundedMap(self.MAX_RECORDERS)

    def on_status(self, status: m.Status) -> None:
        """Follow a recorder's Status: where its output starts while it is ready, forgotten once
        it is not."""
        if status.service != "tool" or "output_start_ns" not in status.info:
            return
        if status.state != "ready":
            self.recorders.pop(status.instance, None)
            return
        try:
            start = int(status.info["output_start_ns"])
        except ValueError:
            return
        self.recorders[status.instance] = (status.info.get("output", ""), start, time.monotonic())

    def pointer(self, stamp_ns: int, now_ns: int | None = None) -> dict | None:
        """``{"file", "offset_s"}`` of a moment in the newest running recording, or None. The
        moment is ``stamp_ns`` (an event's frame time) when it lies within the recording, else
        ``now_ns`` (when it arrived: a replay's recorded stamps are not on the recording's clock)."""
        live = [r for r in self.recorders.values() if time.monotonic() - r[2] <= self.STALE_S]
        if not live:
            return None
        file, start, _ = max(live, key=lambda r: r[1])
        now_ns = time.time_ns() if now_ns is None else now_ns
        moment = stamp_ns if start <= stamp_ns <= now_ns else now_ns
        return {"file": file, "offset_s": round(max(moment - start, 0) / 1e9, 3)}
