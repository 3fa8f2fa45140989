"""Lossless flow control: the credit protocol's bookkeeping, pure and I/O-free.

Consumers (detector replicas, or any script) publish ``Credit`` messages on
``<prefix>/<camera>/credit``. Each says how many more frames the consumer can take (``free``),
how many frames it works on at once (``workers``), how many frames of this camera run it has
received so far (``received``) and which seqs it has finished (``done``). The camera counts the
frames it has sent to each consumer, so ``sent - received`` frames are still on the wire. Every
field is a state, not a delta: a credit can be lost, repeated or reordered without harm.

A frame lives through three states in the camera, and only the last one frees it:

- **assigned**: sent to one consumer, not yet done. A consumer that leaves (its token goes, its
  credits stop) or misses the frame's deadline gives it back, and it goes to another consumer.
- **detected**: a consumer said it is done. The frame is kept: its detections are not safe until
  the tracker has them in a checkpoint.
- **retired**: the tracker's ``Ack`` watermark passed it. Nothing will ever need it again.

The tracker's acknowledgement, not the detector's, retires a frame, so whichever single service
dies the frames it had are sent again. Duplicates that this can cause (a slow consumer finishing
a frame that was already handed on, a tracker replaying what it published after its checkpoint)
carry the same seq and are dropped downstream.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from shared.messages import Ack, Credit

DEFAULT_WINDOW = 2
"""Two frames per consumer: it works on one while the next is already on its way."""
MAX_HOLD = 16
"""A consumer never holds more frames than this, whatever it claims."""


@dataclass
class _Consumer:
    free: int = 0
    workers: int = 1
    received: int = 0
    sent: int = 0
    last_heard: float = 0.0
    last_assigned: float = 0.0
    base: int = 0
    """``received`` of its first credit, when that was about our stream (a camera restart)."""
    inflight: dict[int, tuple[float, int]] = field(default_factory=dict)
    """seq -> (when it was assigned, which frame sent to it that was: 1, 2, ...)."""
    service_s: float | None = None
    """Smoothed time from assignment to done."""
    suspect: bool = False
    """Missed a deadline: no new frames until it finishes one."""

    def capacity(self) -> int:
        hold = min(self.workers + 1, MAX_HOLD)
        return min(self.free - (self.sent - self.received), hold - len(self.inflight))


@dataclass
class LedgerStats:
    """What a CreditLedger has counted: deadlines missed, consumers expired, frames detected
    again and stale Acks."""

    deadline_missed: int = 0
    consumers_expired: int = 0
    redetect: int = 0
    stale_acks: int = 0


class CreditLedger:
    """The camera's view of its consumers and of every frame it sent that is not yet retired.

    Args:
        stream: the camera run; credits about another run count nothing received.
        timeout_s: a consumer not heard from for this long is dropped.
        min_deadline_s: the shortest deadline for a frame at a consumer.
        deadline_factor: the deadline is this many times the consumer's service time.
        redetect_after_s: a detected frame that the tracker still lacks after this long, while it
            is the one the tracker waits for, is detected again.
    """

    def __init__(
        self,
        stream: str,
        timeout_s: float = 2.0,
        min_deadline_s: float = 2.0,
        deadline_factor: float = 5.0,
        redetect_after_s: float = 2.0,
    ):
        self.stream = stream
        self.timeout_s = timeout_s
        self.min_deadline_s = min_deadline_s
        self.deadline_factor = deadline_factor
        self.redetect_after_s = redetect_after_s
        self.consumers: dict[str, _Consumer] = {}
        self.live: set[str] | None = None
        """Consumers with a liveliness token; None: not tracked (every consumer is live)."""
        self.owner: dict[int, str] = {}
        self.detected: dict[int, float] = {}
        """seq -> when it was done by a consumer, for seqs not yet retired."""
        self.retired_below = 0
        self.applied_below = 0
        self.applied_since = 0.0
        self.tracker_run = ""
        self.missing_since: dict[int, float] = {}
        """Detected seqs the tracker's Acks do not list as held: since when (see ``_missing``)."""
        self.stats = LedgerStats()

    # -- consumers -----------------------------------------------------------------------------
    def on_credit(self, credit: Credit, now: float) -> None:
        """Take a consumer's Credit: its free slots, workers and what it received, and each seq it
        has done (once, for the assignment it answers); a consumer first heard of is added."""
        consumer = self.consumers.get(credit.consumer)
        if consumer is None:
            consumer = self.consumers[credit.consumer] = _Consumer()
            # What it received from an earlier camera process of this run is not ours to count.
            consumer.base = credit.received if credit.stream == self.stream else 0
        consumer.last_heard = now
        consumer.free = credit.free
        consumer.workers = max(1, credit.workers)
        received = credit.received - consumer.base if credit.stream == self.stream else 0
        consumer.received = min(max(consumer.received, received), consumer.sent)
        for seq in credit.done:
            assigned = consumer.inflight.get(seq)
            # A done that predates our latest assignment of this seq (the consumer had done it
            # once already) says nothing about the frame it has not even received yet.
            if assigned is None or received < assigned[1]:
                continue
            del consumer.inflight[seq]
            elapsed = now - assigned[0]
            consumer.service_s = elapsed if consumer.service_s is None else (0.8 * consumer.service_s + 0.2 * elapsed)
            consumer.suspect = False
            owner = self.owner.pop(seq, None)
            if owner is not None and owner != credit.consumer and owner in self.consumers:
                self.consumers[owner].inflight.pop(seq, None)  # handed on, done here first
            if seq >= self.retired_below:
                self.detected[seq] = now

    def set_live(self, names: set[str]) -> None:
        """The consumers whose liveliness tokens exist; only they get frames."""
        self.live = set(names)

    def pick(self) -> str | None:
        """The live consumer with the most room; ties go to the one served longest ago."""
        best, best_key = None, None
        for name, c in self.consumers.items():
            if c.suspect or (self.live is not None and name not in self.live):
                continue
            cap = c.capacity()
            if cap <= 0:
                continue
            key = (cap, -c.last_assigned)
            if best_key is None or key > best_key:
                best, best_key = name, key
        return best

    def assign(self, name: str, seq: int, now: float) -> None:
        """Record that frame ``seq`` went to consumer ``name`` at ``now``."""
        consumer = self.consumers[name]
        consumer.sent += 1
        consumer.last_assigned = now
        consumer.inflight[seq] = (now, consumer.sent)
        self.owner[seq] = name
        self.detected.pop(seq, None)

    def drop(self, name: str) -> list[int]:
        """Forget a consumer; returns its unfinished seqs, oldest first, to be sent again."""
        consumer = self.consumers.pop(name, None)
        if consumer is None:
            return []
        for seq in consumer.inflight:
            if self.owner.get(seq) == name:
                del self.owner[seq]
        return sorted(consumer.inflight)

    def deadline(self, consumer: _Consumer) -> float:
        """How long ``consumer`` may hold a frame before it is handed on: ``deadline_factor``
        times its measured time a frame, and at least ``min_deadline_s``."""
        measured = consumer.service_s or 0.0
        return max(self.min_deadline_s, self.deadline_factor * measured)

    def expire(self, now: float) -> list[int]:
        """Seqs to send again: those of consumers gone quiet, those past their deadline, and the
        detected frame the tracker has been waiting on for too long."""
        seqs: list[int] = []
        for name in [n for n, c in self.consumers.items() if now - c.last_heard > self.timeout_s]:
            self.stats.consumers_expired += 1
            seqs.extend(self.drop(name))
        for name, consumer in self.consumers.items():
            limit = self.deadline(consumer)
            for seq, (at, _) in list(consumer.inflight.items()):
                if now - at > limit and self.owner.get(seq) == name:
                    # Leave it in the consumer's inflight (it still holds it) but hand it on.
                    del self.owner[seq]
                    consumer.suspect = True
                    self.stats.deadline_missed += 1
                    seqs.append(seq)
        waiting = self.applied_below
        detected_at = self.detected.get(waiting)
        if detected_at is not None and now - max(detected_at, self.applied_since) > self.redetect_after_s:
            del self.detected[waiting]
            self.stats.redetect += 1
            seqs.append(waiting)
        return sorted(set(seqs))

    # -- the tracker's side ----------------------------------------------------------------------
    def on_ack(self, ack: Ack, now: float) -> tuple[list[int], list[int]]:
        """Apply a tracker acknowledgement: (retired seqs, seqs to detect again).

        A new tracker run restored an older checkpoint, so what was detected after it must be
        detected again: those detections went to the tracker that died.
        """
        if ack.stream != self.stream:
            self.stats.stale_acks += 1
            return [], []
        redo: list[int] = []
        if ack.tracker_run != self.tracker_run:
            if self.tracker_run:
                redo = sorted(s for s in self.detected if s >= ack.retired_below)
                for seq in redo:
                    del self.detected[seq]
            self.tracker_run = ack.tracker_run
            self.retired_below = min(self.retired_below, ack.retired_below)
        if ack.applied_below != self.applied_below:
            self.applied_below, self.applied_since = ack.applied_below, now
        if ack.held is not None:
            redo += self._missing(ack.applied_below, set(ack.held), now)
        retired = []
        if ack.retired_below > self.retired_below:
            retired = [s for s in self.detected if s < ack.retired_below]
            for seq in retired:
                del self.detected[seq]
            # The tracker has it, so whatever a consumer still does with it no longer matters
            # (its done can arrive after the tracker's ack).
            for seq in [s for s in self.owner if s < ack.retired_below]:
                holder = self.consumers.get(self.owner.pop(seq))
                if holder is not None:
                    holder.inflight.pop(seq, None)
                retired.append(seq)
            self.retired_below = ack.retired_below
        return sorted(retired), redo

    def _missing(self, applied_below: int, held: set[int], now: float) -> list[int]:
        """Detected seqs that the tracker neither applied nor holds, for ``redetect_after_s``
        in a row: their detections went nowhere (a tracker not subscribed yet: one restarted
        together with the camera, whose fresh ledger saw no run change). Detected again. A
        seq missing from one Ack only (its detections still on their way) is not."""
        missing = {s for s in self.detected if s >= applied_below and s not in held}
        self.missing_since = {s: t for s, t in self.missing_since.items() if s in missing}
        redo = []
        for seq in sorted(missing):
            since = self.missing_since.setdefault(seq, now)
            if now - since > self.redetect_after_s:
                redo.append(seq)
                del self.detected[seq], self.missing_since[seq]
        self.stats.redetect += len(redo)
        return redo

    def needs_sending(self, seq: int) -> bool:
        """False for a seq queued for sending that meanwhile got done, retired or reassigned."""
        return seq >= self.retired_below and seq not in self.owner and seq not in self.detected

    def in_flight(self) -> int:
        """Frames assigned and not yet done."""
        return len(self.owner)

    def unretired(self) -> int:
        """Frames the camera must still keep: in flight, or done but not yet retired."""
        return len(self.owner) + len(self.detected)

    def usable(self) -> bool:
        """True while some live consumer could take frames now or once it finishes one."""
        return any(not c.suspect and (self.live is None or n in self.live) for n, c in self.consumers.items())


class CreditGiver:
    """A consumer's side: what to put in its next Credit for one camera."""

    def __init__(
        self, camera_id: str, consumer: str, window: int = DEFAULT_WINDOW, keep_done: int = 16, workers: int = 1
    ):
        self.camera_id = camera_id
        self.consumer = consumer
        self.window = window
        self.workers = workers
        self.stream = ""
        self.received = 0
        self.holding = 0
        self.done: deque[int] = deque(maxlen=keep_done)

    def on_frame(self, stream: str, seq: int | None = None) -> None:
        """A frame of ``stream`` arrived (a new stream starts the counts again); a seq sent again
        is not done until it is done again."""
        if stream != self.stream:  # a new camera run: counting starts again
            self.stream, self.received, self.holding = stream, 0, 0
            self.done.clear()
        self.received += 1
        self.holding += 1
        if seq is not None and seq in self.done:  # sent again: not done until it is done again
            self.done.remove(seq)

    def on_done(self, seq: int) -> None:
        """Frame ``seq`` is done: its slot is free, and the next credit says so."""
        self.holding = max(0, self.holding - 1)
        self.done.append(seq)

    def credit(self) -> Credit:
        """The Credit to send now: the window's free slots, the workers, and what this stream has
        received and done."""
        return Credit(
            camera_id=self.camera_id,
            consumer=self.consumer,
            free=max(0, self.window - self.holding),
            workers=self.workers,
            stream=self.stream,
            received=self.received,
            done=list(self.done),
        )
