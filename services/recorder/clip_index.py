"""A clips folder (``visionmesh record --clips DIR``): the clips' names, their index and their budget.

Each clip's name follows from its event alone, so the monitor can link an event to its clip as
soon as the event happens, before the clip is finished (``services/monitor/clips.py``):

- a track's clip (its ``new`` to its ``end``): ``track_<camera>_<tracker run>_<track id>``;
- a zone event's clip: ``zone_<camera>_<tracker run>_<zone>_<kind>[-<direction>]_<track id>_<seq>``,

then ``.mcap`` or ``.mp4``; a tracker run's ``#`` becomes ``-``. ``clips.jsonl`` has one line
per finished clip (``ClipRecord``). The folder is kept within a size and an age: the oldest
clips go first, each counted (``clips_deleted``).
"""

from __future__ import annotations

import json
import os
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

INDEX = "clips.jsonl"
FORMATS = ("mcap", "mp4")
CLIP_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,250}\.(mcap|mp4)")
"""What a clip's file name may be, whole (``fullmatch``): the only names the monitor serves."""


def _part(text: str) -> str:
    return text.replace("#", "-")


def track_clip(camera_id: str, tracker: str, track_id: int, fmt: str = "mcap") -> str:
    """The file name of a track's clip."""
    return f"track_{camera_id}_{_part(tracker)}_{track_id}.{fmt}"


def zone_clip(
    camera_id: str, tracker: str, zone: str, kind: str, direction: str, track_id: int, seq: int, fmt: str = "mcap"
) -> str:
    """The file name of a zone event's clip."""
    what = f"{kind}-{direction}" if direction else kind
    return f"zone_{camera_id}_{_part(tracker)}_{zone}_{what}_{track_id}_{seq}.{fmt}"


@dataclass
class ClipRecord:
    """One line of ``clips.jsonl``: a finished clip."""

    file: str
    kind: str
    """'track' (a track's new → end) or 'zone' (one zone event)."""
    camera_id: str
    tracker: str
    track_id: int
    label: str
    start_ns: int
    """The first moment the clip holds (media time: the frames' stamps), pre-roll included."""
    end_ns: int
    """The last moment, post-roll included."""
    event_ids: list[int] = field(default_factory=list)
    """A track clip: its TrackEvents' ids (``new`` and ``end``, as seen)."""
    zone: str = ""
    zone_kind: str = ""
    direction: str = ""
    seq: int = -1
    """A zone clip: its ZoneEvent's seq."""
    frames: int = 0
    bytes: int = 0
    written_ns: int = 0
    """When the clip was finished (wall clock): its age for the budget."""


class ClipFolder:
    """The clips folder: its index, kept within ``max_bytes`` (0: no limit) and ``max_age_s``
    (0: none). ``counters``: ``clips_written``, ``clips_deleted``."""

    def __init__(self, folder: str | Path, max_bytes: int, max_age_s: float, counters: dict):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.max_bytes, self.max_age_s, self.counters = max_bytes, max_age_s, counters
        self.records: list[ClipRecord] = self._read()

    @property
    def index(self) -> Path:
        return self.folder / INDEX

    def _read(self) -> list[ClipRecord]:
        try:
            lines = self.index.read_text(encoding="utf-8").splitlines()
        except OSError:
            return []
        records = []
        for line in lines:
            try:
                records.append(ClipRecord(**json.loads(line)))
            except (ValueError, TypeError):
                continue  # a line torn by a crash mid-write
        return records

    def path(self, name: str) -> Path:
        return self.folder / name

    def add(self, record: ClipRecord) -> None:
        """A finished clip: into the index, then the budget kept."""
        record.written_ns = record.written_ns or time.time_ns()
        self.records.append(record)
        with self.index.open("a", encoding="utf-8") as f:
            f.write(json.dumps(asdict(record), separators=(",", ":")) + "\n")
        self.counters["clips_written"] = self.counters.get("clips_written", 0) + 1
        self.keep_budget()

    def keep_budget(self, now_ns: int | None = None) -> int:
        """Delete the oldest clips until the folder is within its size and age; how many went."""
        now_ns = time.time_ns() if now_ns is None else now_ns
        total = sum(r.bytes for r in self.records)
        gone = 0
        while self.records:
            oldest = self.records[0]
            too_old = self.max_age_s and now_ns - oldest.written_ns > self.max_age_s * 1e9
            too_big = self.max_bytes and total > self.max_bytes
            if not (too_old or too_big) or (len(self.records) == 1 and not too_old):
                break  # the newest clip stays even if it alone is over the size
            self.records.pop(0)
            total -= oldest.bytes
            try:
                os.remove(self.path(oldest.file))
            except OSError:
                pass  # already gone: the index forgets it all the same
            gone += 1
        if gone:
            self.counters["clips_deleted"] = self.counters.get("clips_deleted", 0) + gone
            self._rewrite()
        return gone

    def _rewrite(self) -> None:
        tmp = self.index.with_suffix(".tmp")
        tmp.write_text("".join(json.dumps(asdict(r), separators=(",", ":")) + "\n" for r in self.records))
        os.replace(tmp, self.index)
