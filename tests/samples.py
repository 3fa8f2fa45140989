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
