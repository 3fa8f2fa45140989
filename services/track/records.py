"""What ``visionmesh track`` writes per frame, as plain data: MOTChallenge rows, JSON Lines
records and the per-frame line's objects. Pure: no I/O."""

from __future__ import annotations

import msgspec

from shared import messages as m


def shown(tracks: list[m.Track]) -> list[m.Track]:
    """The tracks matched in this frame: a 'lost' track's box is a prediction, not a sighting."""
    return [t for t in tracks if t.state == "tracked"]


def mot_rows(frame: int, tracks: list[m.Track]) -> list[str]:
    """MOTChallenge result rows ``frame,id,x,y,w,h,score,-1,-1,-1`` (``frame`` from 1, box
    top-left and size in pixels) for the tracks matched in this frame."""
    rows = []
    for t in shown(tracks):
        x1, y1, x2, y2 = t.box
        rows.append(f"{frame},{t.track_id},{x1:.2f},{y1:.2f},{x2 - x1:.2f},{y2 - y1:.2f},{t.score:.4f},-1,-1,-1")
    return rows


def event_record(event: m.TrackEvent) -> dict:
    """An event as JSON: every field but the thumbnail (there is none in track)."""
    out = msgspec.to_builtins(event)
    for name in ("thumbnail_jpeg", "thumbnail_note"):
        out.pop(name, None)
    return out


def frame_record(
    source: str, frame: int, tracks: m.Tracks, events: list[m.TrackEvent], width: int, height: int
) -> dict:
    """One frame's JSON Lines record: its tracks (every state) and the events it caused."""
    return {
        "source": source,
        "camera_id": tracks.camera_id,
        "frame": frame,
        "seq": tracks.seq,
        "stamp_ns": tracks.stamp_ns,
        "width": width,
        "height": height,
        "tracks": [msgspec.to_builtins(t) for t in tracks.tracks],
        "events": [event_record(e) for e in events],
    }


def end_record(source: str, camera_id: str, frames: int, events: list[m.TrackEvent], unique: dict[str, int]) -> dict:
    """A source's closing record: the events its end caused and its unique counts."""
    return {
        "source": source,
        "camera_id": camera_id,
        "end_of_stream": True,
        "frames": frames,
        "events": [event_record(e) for e in events],
        "unique": unique,
    }


def labelled(tracks: list[m.Track]) -> list[dict]:
    """The per-frame line's objects (``progress_line`` counts them by label)."""
    return [{"label": t.label} for t in shown(tracks)]


def unique_text(unique: dict[str, int]) -> str:
    """``person=6, car=2`` (most first); ``none`` when nothing was counted."""
    return ", ".join(f"{label}={n}" for label, n in sorted(unique.items(), key=lambda kv: (-kv[1], kv[0]))) or "none"
