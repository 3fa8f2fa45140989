"""Event thumbnails, cropped by the camera: the tracker asks for a box of one frame, not for frames.

The tracker used to receive every frame in full to crop a few thumbnails. Now it asks the
camera's snapshot queryable (services/camera/snapshots.py) for the crop of a track's best box
and gets back a JPEG of a few kB. The query does not wait: the reply comes back through the
tracker's inbox, where its worker picks it up between two frames.
"""

from __future__ import annotations

from collections.abc import Callable, MutableMapping

import zenoh

from shared.keys import Keys

MAX_PENDING = 64
"""Crops asked for and not yet answered, across cameras: more are not asked for."""

Query = Callable[[str, Callable[[bytes | None], None], Callable[[], None]], None]
"""``query(selector, on_reply, on_done)``: ask, without waiting; ``on_reply(payload or None for
an error reply)`` per reply, then ``on_done()``."""


def zenoh_query(session: zenoh.Session, timeout_s: float = 1.0) -> Query:
    """The ``Query`` of a Zenoh session: a get that does not wait, its replies in callbacks."""

    def query(selector: str, on_reply: Callable[[bytes | None], None], on_done: Callable[[], None]) -> None:
        def reply(r: zenoh.Reply) -> None:
            on_reply(r.ok.payload.to_bytes() if r.ok is not None else None)

        session.get(selector, zenoh.handlers.Callback(reply, on_done), timeout=timeout_s)

    return query


class ThumbnailFetcher:
    """Asks cameras for the crops of tracked objects, one at a time per track, the replies
    going to the tracker's inbox (``deliver``).

    Args:
        query: how to ask (``zenoh_query(session)`` in the service).
        keys: the key space (the cameras' snapshot keys).
        deliver: puts an inbox item, from whatever thread the reply comes on.
        counters: the service's counters.
    """

    def __init__(self, query: Query, keys: Keys, deliver: Callable[[tuple], None], counters: MutableMapping[str, int]):
        self.query = query
        self.keys = keys
        self.deliver = deliver
        self.counters = counters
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

        def on_reply(jpeg: bytes | None) -> None:
            if jpeg is not None:
                self.deliver(("thumb", (camera_id, track_id, score, jpeg)))

        def on_done() -> None:
            self.deliver(("thumb_done", ident))

        try:
            self.query(selector, on_reply, on_done)
        except Exception:  # a closing session: no thumbnail, nothing else lost
            self.pending.discard(ident)

    def done(self, ident: tuple[str, int]) -> None:
        """The fetch for ``ident`` is over (answered or not): another may be asked for."""
        self.pending.discard(ident)
