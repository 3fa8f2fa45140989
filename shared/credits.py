"""Lossless flow control: the credit protocol's bookkeeping, pure and I/O-free.

Consumers (detector replicas, or any script) publish ``Credit`` messages on
``<prefix>/<camera>/credit``. Each says how many more frames the consumer can take (``free``),
how many frames of this camera run it has received so far (``received``) and which seqs it has
finished (``done``). The camera keeps a count of the frames it has sent to each consumer, so
``sent - received`` frames are still on the wire and the consumer's real capacity is
``free - (sent - received)``. Every field is a state, not a delta, so a credit can be lost,
repeated or reordered without harm, and consumers refresh it a few times a second.

A frame is in flight from its assignment until a credit lists it as done. When a consumer goes
away (its liveliness token disappears, or its credits stop), its in-flight frames are handed to
the others, so no frame is lost and, barring a consumer dying mid-frame, none is done twice.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from shared.messages import Credit

DEFAULT_WINDOW = 2
"""Two frames per consumer: it works on one while the next is already on its way."""


@dataclass
class _Consumer:
    free: int = 0
    received: int = 0
    sent: int = 0
    last_heard: float = 0.0
    inflight: set[int] = field(default_factory=set)
    last_assigned: float = 0.0

    def capacity(self) -> int:
        return self.free - (self.sent - self.received)


class CreditLedger:
    """The camera's view of its consumers."""

    def __init__(self, stream: str, timeout_s: float = 2.0):
        self.stream = stream
        self.timeout_s = timeout_s
        self.consumers: dict[str, _Consumer] = {}
        self.owner: dict[int, str] = {}

    def on_credit(self, credit: Credit, now: float) -> None:
        consumer = self.consumers.get(credit.consumer)
        if consumer is None:
            consumer = self.consumers[credit.consumer] = _Consumer()
        consumer.last_heard = now
        consumer.free = credit.free
        # A credit about another run (or none yet) has received nothing of ours.
        received = credit.received if credit.stream == self.stream else 0
        consumer.received = min(max(consumer.received, received), consumer.sent)
        for seq in credit.done:
            owner = self.owner.get(seq)
            if owner is not None:
                del self.owner[seq]
                if owner in self.consumers:
                    self.consumers[owner].inflight.discard(seq)

    def pick(self) -> str | None:
        """The consumer with the most room; ties go to the one served longest ago."""
        best, best_key = None, None
        for name, c in self.consumers.items():
            cap = c.capacity()
            if cap <= 0:
                continue
            key = (cap, -c.last_assigned)
            if best_key is None or key > best_key:
                best, best_key = name, key
        return best

    def assign(self, name: str, seq: int, now: float) -> None:
        consumer = self.consumers[name]
        consumer.sent += 1
        consumer.last_assigned = now
        consumer.inflight.add(seq)
        self.owner[seq] = name

    def drop(self, name: str) -> list[int]:
        """Forget a consumer; returns its unfinished seqs, oldest first, to be re-sent."""
        consumer = self.consumers.pop(name, None)
        if consumer is None:
            return []
        for seq in consumer.inflight:
            self.owner.pop(seq, None)
        return sorted(consumer.inflight)

    def expire(self, now: float) -> list[int]:
        """Drop the consumers not heard from within the timeout; their seqs to re-send."""
        stale = [n for n, c in self.consumers.items() if now - c.last_heard > self.timeout_s]
        seqs: list[int] = []
        for name in stale:
            seqs.extend(self.drop(name))
        return sorted(seqs)

    def in_flight(self) -> int:
        return len(self.owner)


class CreditGiver:
    """A consumer's side: what to put in its next Credit for one camera."""

    def __init__(self, camera_id: str, consumer: str, window: int = DEFAULT_WINDOW, keep_done: int = 16):
        self.camera_id = camera_id
        self.consumer = consumer
        self.window = window
        self.stream = ""
        self.received = 0
        self.holding = 0
        self.done: deque[int] = deque(maxlen=keep_done)

    def on_frame(self, stream: str) -> None:
        if stream != self.stream:  # a new camera run: counting starts again
            self.stream, self.received = stream, 0
        self.received += 1
        self.holding += 1

    def on_done(self, seq: int) -> None:
        self.holding = max(0, self.holding - 1)
        self.done.append(seq)

    def credit(self) -> Credit:
        return Credit(camera_id=self.camera_id, consumer=self.consumer,
                      free=max(0, self.window - self.holding), stream=self.stream,
                      received=self.received, done=list(self.done))
