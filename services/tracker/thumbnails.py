"""Event thumbnails, cropped by the camera: the tracker asks for a box of one frame, not for frames.

The tracker used to receive every frame in full to crop a few thumbnails. Now it asks the
camera's snapshot queryable (services/camera/snapshots.py) for the crop of a track's best box
and gets back a JPEG of a few kB. The query does not wait: the reply comes back through the
tracker's inbox, where its worker picks it up between two frames.
"""

from __future__ import annotations

import time
from collections.abc import Callable, MutableMapping

import zenoh

from shared.keys import Keys

MAX_PENDING = 64
"""Crops asked for and not yet answered, across cameras: more are not asked for."""
MAX_TRIES = 3
"""Fetches of one track's crop that may fail before its 'new' event goes out without one."""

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
    going to the tracker's inbox (``deliver``). It remembers why a track's fetches failed, so
    that an event without a crop can say why (``why_missing``), and when to stop waiting for one
    (``gave_up``). A failed track is asked again with its next tracked frame.

    Args:
        query: how to ask (``zenoh_query(session)`` in the service).
        keys: the key space (the cameras' snapshot keys).
        deliver: puts an inbox item, from whatever thread the reply comes on.
        counters: the service's counters.
        timeout_s: the query's timeout (a fetch that took this long went unanswered).
        clock: monotonic seconds.
    """

    def __init__(
        self,
        query: Query,
        keys: Keys,
        deliver: Callable[[tuple], None],
        counters: MutableMapping[str, int],
        timeout_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.query = query
        self.keys = keys
        self.deliver = deliver
        self.counters = counters
        self.timeout_s = timeout_s
        self.clock = clock
        self.pending: dict[tuple[str, int], float] = {}
        """Fetches asked for and not done: when each was asked."""
        self.failures: dict[tuple[str, int], tuple[int, str]] = {}
        """Tracks whose fetches failed: how many in a row, and why the last one did."""

    def request(self, camera_id: str, stream: str, seq: int, track_id: int, score: float, box) -> None:
        """Ask for the crop of ``box`` in frame ``seq``; the reply arrives in the inbox as
        ``("thumb", (camera_id, track_id, score, jpeg))``, and ``("thumb_done", (ident, why))``
        after (``why``: None once a crop came, else the reason there was none)."""
        ident = (camera_id, track_id)
        if ident in self.pending:
            return
        if len(self.pending) >= MAX_PENDING:
            self._failed(ident, f"{MAX_PENDING} crops already on their way")
            return
        self.pending[ident] = asked = self.clock()
        self.counters["thumbnails_requested"] += 1
        x1, y1, x2, y2 = (float(v) for v in box)
        selector = f"{self.keys.snapshot(camera_id)}?seq={seq};stream={stream};box={x1:.1f},{y1:.1f},{x2:.1f},{y2:.1f}"
        got: list[bool] = []  # the replies of this one query (Zenoh calls back one at a time)

        def on_reply(jpeg: bytes | None) -> None:
            got.append(jpeg is not None)
            if jpeg is not None:
                self.deliver(("thumb", (camera_id, track_id, score, jpeg)))

        def on_done() -> None:
            self.deliver(("thumb_done", (ident, self._why(got, seq, self.clock() - asked))))

        try:
            self.query(selector, on_reply, on_done)
        except Exception as exc:  # a closing session: no thumbnail, nothing else lost
            self.pending.pop(ident, None)
            self._failed(ident, f"not asked: {type(exc).__name__}")

    def _why(self, got: list[bool], seq: int, elapsed_s: float) -> str | None:
        if any(got):
            return None
        if got:
            return f"the camera refused the crop of frame {seq}"
        if elapsed_s >= 0.9 * self.timeout_s:
            return f"no answer from the camera in {self.timeout_s:g} s"
        return f"the camera no longer held frame {seq}"

    def _failed(self, ident: tuple[str, int], why: str) -> None:
        tries = self.failures.get(ident, (0, ""))[0] + 1
        self.failures[ident] = (tries, why)
        self.counters["thumbnails_failed"] += 1

    def done(self, ident: tuple[str, int], why: str | None = None) -> None:
        """The fetch for ``ident`` is over: a crop came (``why`` None) or not, and why."""
        if self.pending.pop(ident, None) is None:
            return  # forgotten meanwhile (its track ended)
        if why is None:
            self.failures.pop(ident, None)
        else:
            self._failed(ident, why)

    def gave_up(self, camera_id: str, track_id: int) -> bool:
        """True once ``MAX_TRIES`` fetches in a row failed: its event waits no longer."""
        return self.failures.get((camera_id, track_id), (0, ""))[0] >= MAX_TRIES

    def why_missing(self, camera_id: str, track_id: int) -> str:
        """Why this track has no crop (for the event's ``thumbnail_note``)."""
        ident = (camera_id, track_id)
        if ident in self.failures:
            tries, why = self.failures[ident]
            return f"{why} ({tries} {'try' if tries == 1 else 'tries'})"
        if ident in self.pending:
            return f"the crop was still on its way after {self.clock() - self.pending[ident]:.1f} s"
        return "no crop asked for: the object was not seen well enough yet"

    def forget(self, camera_id: str, track_id: int) -> None:
        """The track ended: its failures, and a fetch still on its way, no longer matter."""
        self.failures.pop((camera_id, track_id), None)
        self.pending.pop((camera_id, track_id), None)
