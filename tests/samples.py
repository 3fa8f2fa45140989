"""Messages the tests and the benchmarks make up: what a camera or a detector would publish."""

from __future__ import annotations

import numpy as np

from shared import messages as m


def person(box, score: float = 0.8, **fields) -> m.Detection:
    """A person (class 0) at ``box`` (x1, y1, x2, y2 in pixels); ``fields``: the 3D ones."""
    return m.Detection(class_id=0, label="person", score=score, box=[float(v) for v in box], **fields)


def detections(objects, camera_id: str = "cam0", seq: int = 0, stamp_ns: int = 0, **fields) -> m.Detections:
    """A detector's Detections of ``objects`` (m.Detection) in a 640x480 frame, its timings zero;
    ``fields`` set any other field (``width``, ``model``, ``publish_ns``...)."""
    header = {
        "width": 640,
        "height": 480,
        "model": "test",
        "instance": "d",
        "preprocess_ms": 0.0,
        "inference_ms": 0.0,
        "postprocess_ms": 0.0,
        "publish_ns": 0,
    }
    return m.Detections(
        camera_id=camera_id, seq=seq, stamp_ns=stamp_ns, **{**header, **fields}, detections=list(objects)
    )


def bgr_frame(pixels: np.ndarray, camera_id: str = "cam0", seq: int = 0, stamp_ns: int = 0, **fields) -> m.Frame:
    """A camera's raw Frame of ``pixels`` (height x width x 3, uint8, contiguous), not copied."""
    height, width = pixels.shape[:2]
    return m.Frame(
        camera_id=camera_id,
        seq=seq,
        stamp_ns=stamp_ns,
        width=width,
        height=height,
        encoding="bgr8",
        data=memoryview(pixels).cast("B"),
        **fields,
    )


def track(track_id: int, box, score: float = 0.9, **fields) -> m.Track:
    """A tracker's confirmed person track at ``box`` (tracked, 3 hits, 1 s old, standing still);
    ``fields`` set any other field (``label``, ``hits``, ``position_m``...)."""
    values = {"class_id": 0, "label": "person", "velocity": [0.0, 0.0], "age_s": 1.0, "hits": 3, "state": "tracked"}
    return m.Track(track_id=track_id, score=score, box=[float(v) for v in box], **{**values, **fields})


def tracks(objects, camera_id: str = "cam0", seq: int = 0, stamp_ns: int = 0, **fields) -> m.Tracks:
    """A tracker's Tracks of ``objects`` (m.Track), its times zero; ``fields`` set any other field."""
    header = {"detections_publish_ns": 0, "tracking_ms": 0.0, "publish_ns": 0}
    return m.Tracks(camera_id=camera_id, seq=seq, stamp_ns=stamp_ns, **{**header, **fields}, tracks=list(objects))


def event(kind: str, track_id: int, camera_id: str = "cam0", seq: int = 0, stamp_ns: int = 0, **fields) -> m.TrackEvent:
    """A tracker's ``kind`` event ("new", "update", "end") of a person track seen once at ``stamp_ns``
    in frame ``seq``; ``fields`` set any other field (``event_id``, ``thumbnail_jpeg``...)."""
    values = {
        "event_id": track_id,
        "tracker": "t#1",
        "class_id": 0,
        "label": "person",
        "first_seen_ns": stamp_ns,
        "last_seen_ns": stamp_ns,
        "frames_seen": 1,
        "best_score": 0.9,
        "best_box": [0.0, 0.0, 1.0, 1.0],
        "best_seq": seq,
        "publish_ns": stamp_ns,
    }
    return m.TrackEvent(
        camera_id=camera_id, kind=kind, track_id=track_id, seq=seq, stamp_ns=stamp_ns, **{**values, **fields}
    )


def status(service: str, instance: str, state: str = "ready", stamp_ns: int = 0, **fields) -> m.Status:
    """A service's Status (host "h", pid 1, started at 0); ``fields`` set any other field."""
    values = {"host": "h", "pid": 1, "started_ns": 0}
    return m.Status(service=service, instance=instance, state=state, stamp_ns=stamp_ns, **{**values, **fields})
