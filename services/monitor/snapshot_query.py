"""The Zenoh side of the annotated view: a frame from a camera's snapshot queryable."""

from __future__ import annotations

import cv2
import numpy as np
import zenoh

from shared import messages as m
from shared import zsession
from shared.frames import MAX_PIXELS, jpeg_dimensions
from shared.keys import Keys


class SnapshotQuery:
    """``fetch(camera, seq, stream)`` for the view (view.py): asks ``<prefix>/<camera>/snapshot``;
    a reply that is not a JPEG of a bounded size is counted in ``view_rejected``."""

    def __init__(self, session: zenoh.Session, keys: Keys, counters: dict[str, int], timeout_s: float = 0.5):
        self.session, self.keys, self.counters, self.timeout_s = session, keys, counters, timeout_s

    def __call__(self, camera_id: str, seq: int | None, stream: str) -> tuple[m.FrameHeader, np.ndarray] | None:
        key = self.keys.snapshot(camera_id)
        selector = zsession.selector(key, seq=seq, stream=stream) if seq is not None else zsession.selector(key)
        for reply in self.session.get(selector, timeout=self.timeout_s):
            if reply.ok is None:
                continue
            header = m.decode_header(reply.ok.attachment)
            payload = reply.ok.payload.to_bytes()
            size = jpeg_dimensions(payload)
            if header is None or size is None or size[0] * size[1] > MAX_PIXELS:
                self.counters["view_rejected"] = self.counters.get("view_rejected", 0) + 1
                return None
            image = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_COLOR)
            return (header, image) if image is not None else None
        return None
