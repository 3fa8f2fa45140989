"""The camera's snapshot queryable: a recent frame, or a crop of one, for whoever asks.

The tracker (event thumbnails) and the monitor (the live view) need a few frames, not the
stream: they ask ``<prefix>/<camera>/snapshot`` for one frame by seq (the newest by default) and
get a JPEG back, the whole frame or a crop of a box. Full-rate frames go only to detectors.

Selector parameters: ``seq=N`` and ``stream=S`` (default: the newest frame), ``box=x1,y1,x2,y2``
(a crop, at most 160 px on its longer side), ``max_side=N`` (scale the whole frame down).
The reply is ``image/jpeg`` with the frame's FrameHeader as attachment; no reply: not held.
"""

from __future__ import annotations

import queue
import threading
from collections import OrderedDict

import cv2
import zenoh

from shared import messages as m
from shared.frames import frame_image, jpeg_crop
from shared.zsession import query_parameters

RING = 16
"""Recent frames kept for live queries (about half a second at 30 fps)."""


class Snapshots:
    """Recent frames by seq, and a worker that answers queries off Zenoh's thread."""

    def __init__(self, session: zenoh.Session, key: str, svc, extra=None):
        self.svc = svc
        self.extra = extra
        """A callable ``(stream, seq) -> Frame | None`` for frames held elsewhere (lossless)."""
        self.ring: OrderedDict[tuple[str, int], m.Frame] = OrderedDict()
        self.lock = threading.Lock()
        self.queries: queue.Queue = queue.Queue(maxsize=64)
        self._queryable = session.declare_queryable(key, self._on_query)
        self._worker = svc.worker("snapshot", self._step)

    def add(self, frame: m.Frame) -> None:
        with self.lock:
            self.ring[(frame.stream, frame.seq)] = frame
            while len(self.ring) > RING:
                self.ring.popitem(last=False)

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            self.queries.put_nowait(query)
        except queue.Full:  # someone asks faster than we answer: they get no reply
            self.svc.counters["snapshot_queries_dropped"] += 1

    def _find(self, params: dict[str, str]) -> m.Frame | None:
        with self.lock:
            if "seq" not in params:
                return next(reversed(self.ring.values()), None)
            try:
                seq = int(params["seq"])
            except ValueError:
                return None
            stream = params.get("stream", "")
            frame = self.ring.get((stream, seq))
            if frame is None and not stream:
                frame = next((f for (_, s), f in reversed(self.ring.items()) if s == seq), None)
        if frame is None and self.extra is not None:
            frame = self.extra(params.get("stream", ""), int(params["seq"]))
        return frame

    def _answer(self, query: zenoh.Query) -> None:
        params = query_parameters(query)
        frame = self._find(params)
        if frame is None:
            self.svc.counters["snapshot_misses"] += 1
            return
        image = frame_image(frame)
        if "box" in params:
            box = [float(v) for v in params["box"].split(",")]
            if len(box) != 4:
                return
            data = jpeg_crop(image, box)
        else:
            side = int(params.get("max_side", "0") or 0)
            h, w = image.shape[:2]
            if 0 < side < max(h, w):
                scale = side / max(h, w)
                image = cv2.resize(
                    image, (max(1, int(w * scale)), max(1, int(h * scale))), interpolation=cv2.INTER_AREA
                )
            ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 80])
            data = buf.tobytes() if ok else b""
        if not data:
            return
        header = m.encode_header(m.FrameHeader(frame.seq, frame.stamp_ns, "", frame.stream, frame.read_ns))
        query.reply(query.key_expr, data, encoding=zenoh.Encoding.IMAGE_JPEG, attachment=header)
        self.svc.counters["snapshots_served"] += 1

    def _step(self) -> None:
        """One query answered (Service.worker guards it, counting a failure as snapshot_errors)."""
        try:
            query = self.queries.get(timeout=0.2)
        except queue.Empty:
            return
        try:
            self._answer(query)
        finally:
            query.drop()

    def close(self) -> None:
        self._queryable.undeclare()
