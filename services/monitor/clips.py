"""The clips of ``visionmesh record --clips DIR``, as the monitor links and serves them
(``--clips DIR``, ``/clips/<name>``). Pure, no Zenoh.

A clip's name follows from its event alone (services/recorder/clip_index.py), so the events log
links an event to its clip when the event happens; ``/api/events`` links only clips that exist.
Only a plain file directly in the folder, with a clip's name, is ever served: no other name, no
path, no link (``check_clip_name`` is part of the web server's one validation boundary).
"""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path

from shared import messages as m

CONTENT_TYPES = {"mcap": "application/octet-stream", "mp4": "video/mp4"}
CLIP_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,250}\.(mcap|mp4)")
"""What a clip's file name may be, whole (``fullmatch``): the only names served."""


# The recorder's naming rule (services/recorder/clip_index.py), written out again: the monitor
# may not import the recorder (tests/unit/test_layers.py); tests/monitor/test_clips_served.py
# checks that the two agree.
def track_clip(camera_id: str, tracker: str, track_id: int, fmt: str = "mcap") -> str:
    """The file name of a track's clip."""
    return f"track_{camera_id}_{tracker.replace('#', '-')}_{track_id}.{fmt}"


def zone_clip(
    camera_id: str, tracker: str, zone: str, kind: str, direction: str, track_id: int, seq: int, fmt: str = "mcap"
) -> str:
    """The file name of a zone event's clip."""
    what = f"{kind}-{direction}" if direction else kind
    return f"zone_{camera_id}_{tracker.replace('#', '-')}_{zone}_{what}_{track_id}_{seq}.{fmt}"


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
