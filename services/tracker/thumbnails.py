"""Event thumbnails, cropped by the camera: the tracker asks for a box of one frame, not for frames.

The tracker used to receive every frame in full to crop a few thumbnails. Now it asks the
camera's snapshot queryable (services/camera/snapshots.py) for the crop of a track's best box
and gets back a JPEG of a few kB. The query does not wait: the reply comes back through the
tracker's inbox, where its worker picks it up between two frames.
"""

from __future__ import annotations

import zenoh

from shared.keys import Keys

MAX_PENDING = 64
"""Crops asked for and not yet answered, across cameras: more are not asked for."""


class ThumbnailFetcher:
    """Asks cameras for the crops of tracked objects, one at a time per track, the replies
    going to the tracker's inbox."""

    def __init__(self, session: zenoh.Session, keys: Keys, inbox, counters, timeout_s: float = 1.0):
        self.session = session
        self.keys = keys
        self.inbox = inbox
        self.counters = counters
        self.timeout_s = timeout_s
        self.pending: set[tuple[str, int]] = set()

    def request(self, camera_id: str, stream: str, seq: int, track_id: int, score: float, box) -> None:
        """Ask for the crop of ``box`` in frame ``seq``; the reply arrives in the inbox as
        ``("thumb", (camera_id, track_id, score, jpeg))``, and ``("thumb_done", ...)`` after."""
        ident = (camera_id, track_id)
        if ident in self.pending or len(self.pending) >= MAX_PENDING:
            return
        self.pending.add(ident)
        self.counters["thumbnails_requested"] += 1
        x1, y1, x2, y2 = (float(v) for v in box)
        selector = f"{self.keys.snapshot(camera_id)}?seq={seq};stream={stream};box={x1:.1f},{y1:.1f},{x2:.1f},{y2:.1f}"

        def on_reply(reply) -> None:
            if reply.ok is not None:
                self.inbox.put(("thumb", (camera_id, track_id, score, reply.ok.payload.to_bytes())))

        def on_done() -> None:
            self.inbox.put(("thumb_done", ident))

        try:
            self.session.get(selector, zenoh.handlers.Callback(on_reply, on_done), timeout=self.timeout_s)
        except Exception:  # a closing session: no thumbnail, nothing else lost
            self.pending.discard(ident)

    def done(self, ident: tuple[str, int]) -> None:
        """The fetch for ``ident`` is over (answered or not): another may be asked for."""
        self.pending.discard(ident)
