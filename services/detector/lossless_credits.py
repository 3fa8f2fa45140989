"""Lossless flow: the detector's side of the credit protocol (shared/credits.py), and the inbox.

``Credits``: one ``CreditGiver`` per camera, in a bounded map (``evicted.credit_cameras``).
Credits are states, so a lost one heals at the next ``refresh``. ``LosslessIntake``: only the
frames assigned to this replica reach it, on a key of its own; a worker's ``take`` decodes one
and tells the credits it arrived, and ``Credits.done`` that it is finished.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable

import zenoh

from services.detector.publish import Putter
from shared import messages as m
from shared.credits import CreditGiver
from shared.handlers import BoundedMap
from shared.service import Service


def open_credit_publisher(svc: Service, camera_id: str) -> Putter:
    """The publisher of this detector's credits for a camera (express: a credit is never batched)."""
    return svc.publisher(svc.keys.credit(camera_id), m.Credit, express=True)


class Credits:
    """The credits this detector gives each camera it serves."""

    def __init__(
        self,
        svc: Service,
        window: int,
        workers: int,
        open_publisher: Callable[[str], Putter],
        serves: Callable[[str], bool],
        *,
        max_cameras: int = 256,
    ):
        """``open_publisher(camera_id)``: a publisher for that camera's Credit messages."""
        self.svc = svc
        # Each worker needs a frame in hand and one on its way.
        self.window = max(window, workers + 1)
        self.workers = workers
        self._open = open_publisher
        self.serves = serves
        self._lock = threading.Lock()
        self._givers: BoundedMap[str, tuple[CreditGiver, Putter]] = BoundedMap(max_cameras, on_evict=self._evicted)

    def _evicted(self, _camera_id: str, _giver: tuple[CreditGiver, Putter]) -> None:
        self.svc.counters["evicted.credit_cameras"] += 1

    def _giver(self, camera_id: str) -> tuple[CreditGiver, Putter]:
        """Under the lock: the camera's giver, started if new."""
        return self._givers.setdefault_with(
            camera_id,
            lambda: (
                CreditGiver(camera_id, self.svc.instance, self.window, workers=self.workers),
                self._open(camera_id),
            ),
        )

    def on_camera(self, sample: zenoh.Sample) -> None:
        """The cameras' liveliness callback: credits for a camera that comes, none for one that goes."""
        try:
            _, camera_id = self.svc.keys.parse_service(str(sample.key_expr))
        except ValueError:
            return
        if not self.serves(camera_id):
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._giver(camera_id)
            else:
                self._givers.pop(camera_id)
        self.refresh()

    def on_frame(self, frame: m.Frame) -> None:
        """A frame assigned to us arrived (frames before the camera's token reached us start it)."""
        with self._lock:
            self._giver(frame.camera_id)[0].on_frame(frame.stream, frame.seq)

    def done(self, frame: m.Frame) -> None:
        """A frame is finished: its credit goes back to its camera at once."""
        with self._lock:
            entry = self._givers.get(frame.camera_id)
            if entry is not None:
                entry[0].on_done(frame.seq)
        self.refresh(frame.camera_id)

    def refresh(self, only: str | None = None) -> None:
        """Send every camera's (or only one's) credit."""
        with self._lock:
            for camera_id, (giver, pub) in self._givers.items():
                if only is None or camera_id == only:
                    pub.put(m.encode(giver.credit()))

    def holding(self) -> int:
        """Frames received and not yet finished, over all cameras."""
        with self._lock:
            return sum(giver.holding for giver, _ in self._givers.values())


class LosslessIntake:
    """Lossless frames in: those assigned to this replica, in arrival order."""

    def __init__(self, svc: Service, credits: Credits):
        self.svc = svc
        self.credits = credits
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()

    def offer(self, sample: zenoh.Sample) -> None:
        """The assigned-frame subscription's callback."""
        self.inbox.put(sample)

    def pending(self) -> int:
        return self.credits.holding()

    def take(self, timeout: float) -> m.Frame | None:
        """The next assigned frame, decoded and counted with its camera's credits, or None."""
        try:
            sample = self.inbox.get(timeout=timeout)
        except queue.Empty:
            return None
        frame = self.svc.decode(sample, m.Frame)
        if frame is None or not self.credits.serves(frame.camera_id):
            return None
        self.credits.on_frame(frame)
        return frame
