"""The clips of ``visionmesh record --clips DIR``, as the monitor links and serves them
(``--clips DIR``, ``/clips/<name>``). Pure, no Zenoh.

A clip's name follows from its event alone (services/recorder/clip_index.py), so the events log
links an event to its clip when the event happens; ``/api/events`` links only clips that exist.
Only a plain file directly in the folder, with a clip's name, is ever served: no other name, no
path, no link (``check_clip_name`` is part of the web server's one validation boundary).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from services.recorder.clip_index import CLIP_NAME, track_clip, zone_clip
from shared import messages as m

CONTENT_TYPES = {"mcap": "application/octet-stream", "mp4": "video/mp4"}


def check_clip_name(name: str) -> bool:
    """Whether ``name`` may be a clip's file name (no separator, no '..', a clip's suffix)."""
    return bool(CLIP_NAME.fullmatch(name)) and ".." not in name and "/" not in name and "\\" not in name


class ClipLinks:
    """The clips folder ``folder``; ``fmt``: the format ``record --clip-format`` writes there."""

    def __init__(self, folder: str | Path, fmt: str = "mcap"):
        self.folder = Path(folder).resolve()
        self.fmt = fmt

    def name(self, event: m.TrackEvent | m.ZoneEvent) -> str:
        """The file name of ``event``'s clip."""
        if isinstance(event, m.ZoneEvent):
            return zone_clip(event.camera_id, event.tracker, event.zone, event.kind, event.direction,
                             event.track_id, event.seq, self.fmt)  # fmt: skip
        return track_clip(event.camera_id, event.tracker, event.track_id, self.fmt)

    def link(self, event: m.TrackEvent | m.ZoneEvent) -> str:
        """``/clips/<name>`` of ``event``'s clip, whether it is written yet or not (the events log)."""
        return "/clips/" + self.name(event)

    def existing_link(self, event: m.TrackEvent | m.ZoneEvent) -> str:
        """The link of ``event``'s clip if it is in the folder now, else '' (``/api/events``)."""
        return self.link(event) if self.file(self.name(event)) is not None else ""

    def file(self, name: str) -> Path | None:
        """The clip ``name`` if it is a plain file directly in the folder, else None."""
        if not check_clip_name(name):
            return None
        path = self.folder / name
        try:
            info = os.lstat(path)  # lstat: a symbolic link is never followed out of the folder
        except OSError:
            return None
        if not stat.S_ISREG(info.st_mode) or path.parent != self.folder:
            return None
        return path

    @staticmethod
    def content_type(name: str) -> str:
        return CONTENT_TYPES.get(name.rpartition(".")[2], "application/octet-stream")
