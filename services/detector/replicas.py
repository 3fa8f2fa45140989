"""Live flow: which frames are this replica's, and the newest-wins slot they wait in.

``ReplicaSplit``: frames are split by seq among the live replicas, found through liveliness:
no coordinator, and a join or leave rebalances at the next frame. A replica counts only while it
sends heartbeats (shared.handlers.ReplicaSet): a token alone (spoofed, or a replica still
loading) would take a share of the frames that nobody detects. It also counts the frames of ours
that never reached a worker (``frames_dropped``: the newest-wins slot replaced them, or the
transport lost them).

With two or more replicas the camera sends each replica only its own frames, on the replica's
own key ``<prefix>/<camera>/frame/<replica>`` (services/camera/live_replicas.py applies the same
rule), so a replica needs no other frames: ``SharedFrameKey`` keeps the subscription to
``<prefix>/<camera>/frame`` only while this replica is alone (then it takes every frame there,
as before, also from publishers that route nothing: a replay, a test, a tool).

``LiveIntake``: a frame's way in. A frame on our own key is ours: the camera decided. On the
shared key, the Zenoh callback (``offer``) drops frames of other replicas from the attachment
alone, before they can take the slot from one of ours, and frames of a camera that routes to
our key (they are for somebody else); a worker's ``take`` checks again (the split may have
changed meanwhile), asks the motion gate, and only then copies the pixels.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Protocol

import zenoh

from shared import messages as m
from shared.handlers import BoundedMap, CameraCounts, LatestPerKey, ReplicaSet
from shared.service import Service

MAX_SEQ = 2**63 - 1
"""A seq as the schema allows it (FrameHeader, read before the frame is decoded, is not checked)."""
ROUTED_S = 1.0
"""A camera that sent us a frame on our own key this recently routes: its frames on the shared
key are for other consumers (the monitor, the recorder), not a second copy for us."""
MAX_GAP = 100_000
"""A seq jump beyond this many frames (about an hour at 30 fps) is a renumbering, not drops: a
forged seq must not inflate ``frames_dropped`` past what a Status can carry."""


class Gate(Protocol):
    """The motion gate (services/detector/gating.py): skip this frame? (it publishes the skip)."""

    def skips(self, camera_id: str, header: m.FrameHeader) -> bool: ...


class ReplicaSplit:
    """This replica's share of the live frames, and the count of ours that were dropped."""

    def __init__(
        self,
        svc: Service,
        members: ReplicaSet,
        ask_status: Callable[[str, Callable[[], None]], None],
        *,
        counts: CameraCounts | None = None,
        max_cameras: int = 256,
    ):
        """``ask_status(instance, on_answer)``: query a replica's Status, calling ``on_answer()``
        when one comes (the shell does it with a Zenoh get); ``counts``: where
        ``frames_dropped`` goes, in total and per camera (shared with the publisher)."""
        self.svc = svc
        self.counts = counts or CameraCounts(svc.counters)
        self.members = members
        self._ask_status = ask_status
        self._last_seq: BoundedMap[str, tuple[str, int]] = BoundedMap(max_cameras, on_evict=self._evicted)

    def _evicted(self, _camera_id: str, _last: tuple[str, int]) -> None:
        self.svc.counters["evicted.drop_counts"] += 1

    # -- liveliness and heartbeats (Zenoh callbacks) ----------------------------------------
    def on_token(self, sample: zenoh.Sample) -> None:
        try:
            _, instance = self.svc.keys.parse_service(str(sample.key_expr))
        except ValueError:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        self.members.on_token(instance, alive, time.monotonic())
        if alive and instance != self.svc.instance:
            # Its Status now rather than at its next heartbeat (up to a second): a replica that
            # answers is a real one, and both sides agree on the split before the first frame.
            with self.svc.guard("replica_query"):
                self._ask_status(instance, lambda: self.members.on_heartbeat(instance, time.monotonic()))

    def on_status(self, sample: zenoh.Sample) -> None:
        try:
            _, instance = self.svc.keys.parse_service(str(sample.key_expr))
        except ValueError:
            return
        self.members.on_heartbeat(instance, time.monotonic())

    # -- the split ---------------------------------------------------------------------------
    def owns(self, seq: int) -> bool:
        return self.members.owns(seq, time.monotonic())

    def alone(self) -> bool:
        """No other live replica: every frame on the shared key is ours."""
        return len(self.members.members(time.monotonic())) == 1

    def admit(self, camera_id: str, stream: str, seq: int, assigned: bool = False) -> bool:
        """Is this frame ours (``assigned``: the camera sent it on our key, so it is)? Counts
        those that are not, and the frames of ours dropped since the last one of ours admitted
        (a seq gap, in replica strides)."""
        if not assigned and not self.owns(seq):
            self.svc.counters["frames_for_other_replicas"] += 1
            return False
        prev = self._last_seq.get(camera_id)
        if prev is not None and prev[0] == stream and prev[1] < seq <= prev[1] + MAX_GAP:
            dropped = (seq - prev[1]) // len(self.members.members(time.monotonic())) - 1
            if dropped > 0:
                self.counts.add("frames_dropped", camera_id, dropped)
        self._last_seq[camera_id] = (stream, seq)
        return True

    def update_gauges(self) -> None:
        now = time.monotonic()
        self.svc.gauges["replicas"] = len(self.members.members(now))
        self.svc.counters["replicas_silent"] = self.members.silent(now)


class SharedFrameKey:
    """The subscription to ``<prefix>/<camera>/frame``, held only while this replica is alone.
    ``update`` runs from the shell's periodic loop (declaring from a Zenoh callback is not
    allowed); a frame that arrives twice meanwhile is dropped by ``LiveIntake.offer``."""

    def __init__(self, split: ReplicaSplit, declare: Callable[[], zenoh.Subscriber]):
        self.split = split
        self._declare = declare
        self._sub: zenoh.Subscriber | None = declare()

    def update(self) -> None:
        alone = self.split.alone()
        if alone and self._sub is None:
            self._sub = self._declare()
        elif not alone and self._sub is not None:
            self._sub.undeclare()
            self._sub = None

    @property
    def held(self) -> bool:
        return self._sub is not None

    def close(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None


class LiveIntake:
    """Live frames in: the newest per camera wins; a worker takes only frames of ours that the
    gate lets through."""

    def __init__(
        self,
        svc: Service,
        latest: LatestPerKey,
        split: ReplicaSplit,
        serves: Callable[[str], bool],
        gate: Gate | None = None,
        *,
        max_cameras: int = 256,
    ):
        self.svc = svc
        self.latest = latest
        self.split = split
        self.serves = serves
        self.gate = gate
        self._routed: BoundedMap[str, float] = BoundedMap(max_cameras)
        """Cameras that sent us frames on our own key, and when last (under ``_lock``)."""
        self._lock = threading.Lock()

    def offer(self, sample: zenoh.Sample) -> None:
        """The frame subscriptions' callback: hold frames on our key; on the shared key drop
        those of other replicas and of cameras that route to our key, hold the rest."""
        camera_id, consumer = self._frame_key(sample)
        now = time.monotonic()
        if consumer:
            if camera_id is not None:
                with self._lock:
                    self._routed[camera_id] = now
            self.latest(sample)
            return
        if camera_id is not None and self._routes(camera_id, now):
            self.svc.counters["frames_for_other_consumers"] += 1
            return
        header = m.decode_header(sample.attachment)
        if header is not None and not self.split.owns(header.seq):
            self.svc.counters["frames_for_other_replicas"] += 1
            return
        self.latest(sample)

    def _routes(self, camera_id: str, now: float) -> bool:
        with self._lock:
            last = self._routed.get(camera_id)
        return last is not None and now - last < ROUTED_S

    def pending(self) -> int:
        return self.latest.pending()

    def take(self, timeout: float) -> m.Frame | None:
        """The next frame of ours to detect, or None (none came, not ours, skipped, malformed).
        Ours, and the gate's decision, come from the attachment, before decoding: a frame of
        ours that turns out malformed is counted as that (``decode_errors``), never as dropped."""
        sample = self.latest.take(timeout)
        if sample is None:
            return None
        header = m.decode_header(sample.attachment)
        camera_id, consumer = self._frame_key(sample)
        if header is None or camera_id is None or not 0 <= header.seq <= MAX_SEQ:
            return self._decoded(sample, bool(consumer))  # no usable attachment: the frame itself says
        if not self.serves(camera_id) or not self.split.admit(camera_id, header.stream, header.seq, bool(consumer)):
            return None
        if self.gate is not None and self.gate.skips(camera_id, header):
            return None  # before any pixel is copied
        frame = self.svc.decode(sample, m.Frame)
        return frame if frame is not None and self.serves(frame.camera_id) else None

    def _frame_key(self, sample: zenoh.Sample) -> tuple[str | None, str]:
        """``(camera, consumer)`` of the sample's key: consumer "" on the shared key, our name on
        our own (the subscription admits no other); camera None for a key that is neither."""
        try:
            return self.svc.keys.parse_frame(str(sample.key_expr))
        except ValueError:
            return None, ""

    def _decoded(self, sample: zenoh.Sample, assigned: bool) -> m.Frame | None:
        frame = self.svc.decode(sample, m.Frame)
        if frame is None or not self.serves(frame.camera_id):
            return None
        return frame if self.split.admit(frame.camera_id, frame.stream, frame.seq, assigned) else None
