"""Subscribe to key filters and hand every sample to one worker thread, through a bounded queue.

The subscribers have a Zenoh FIFO channel as handler, not a Python callback: Zenoh's receive
thread queues a sample (a reference, no copy) in Rust and goes back to reading the socket
without waiting for the GIL, whatever the writer thread is doing. (Measured in bench/recording.py:
a callback whose process's worker holds the GIL for long stretches loses no frame either; the
rare losses there come from the sending side.) One reader thread per subscriber moves samples
from its channel to the worker's queue, with their arrival time. The queue is bounded twice, in
messages and in bytes (frames are large, status messages tiny); a full queue drops the sample
and counts it (``dropped``, and ``on_drop`` is called so the owner can say so loudly). The
recorder and the Foxglove server share this, so neither ever slows the pipeline down.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable

import zenoh

from shared import messages as m
from shared.service import Service

Handler = Callable[[str, str, bytes, int], None]
"""``handler(key, encoding, payload, receive_ns)``, called on the worker thread."""


def _live_copy(sample: zenoh.Sample) -> bool:
    """A live frame on a replica's own key (``vm/<cam>/frame/<replica>``): with two or more live
    detector replicas the camera sends each frame there and, while someone listens, on
    ``vm/<cam>/frame`` too (docs/protocol.md), so a tap on ``vm/**`` keeps the second only.
    A lossless frame on such a key carries its assignee: that copy is the only one, and kept."""
    parts = str(sample.key_expr).split("/")
    if len(parts) != 4 or parts[2] != "frame":
        return False
    header = m.decode_header(sample.attachment)
    return header is not None and header.assignee == ""


class Tap:
    def __init__(
        self,
        svc: Service,
        filters: list[str],
        handler: Handler,
        queue_size: int,
        idle: Callable[[], None] | None = None,
        queue_bytes: int = 0,
        on_drop: Callable[[zenoh.Sample], None] | None = None,
    ):
        """``queue_bytes``: the most payload bytes waiting (0: no byte bound)."""
        self.svc = svc
        self.handler = handler
        self.idle = idle
        self.on_drop = on_drop
        self.queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self.queue_bytes = queue_bytes
        self.queued_bytes = 0
        self._bytes_lock = threading.Lock()
        self._done = threading.Event()
        self._worker = threading.Thread(target=self._work, name="tap-worker", daemon=True)
        self._worker.start()
        self._subs = [svc.session.declare_subscriber(f, zenoh.handlers.FifoChannel(queue_size)) for f in filters]
        self._readers = [
            threading.Thread(target=self._read, args=(sub.handler,), name="tap-reader", daemon=True)
            for sub in self._subs
        ]
        for reader in self._readers:
            reader.start()

    def _read(self, channel) -> None:
        """Until the subscriber is undeclared: its samples onto the worker's queue."""
        while True:
            try:
                sample = channel.recv()  # blocks without the GIL
            except zenoh.ZError:  # undeclared: the channel is empty and closed
                return
            self._on_sample(sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if _live_copy(sample):
            self.svc.counters["live_replica_copies"] += 1
            return
        size = len(sample.payload)
        self.svc.counters["received"] += 1
        with self._bytes_lock:
            fits = not self.queue_bytes or self.queued_bytes + size <= self.queue_bytes or not self.queued_bytes
            if fits:
                try:
                    self.queue.put_nowait((sample, time.time_ns(), size))
                    self.queued_bytes += size
                except queue.Full:
                    fits = False
        if not fits:
            self.svc.counters["dropped"] += 1
            if self.on_drop is not None:
                self.on_drop(sample)

    def _work(self) -> None:
        while True:
            try:
                sample, recv_ns, size = self.queue.get(timeout=0.2)
            except queue.Empty:
                if self._done.is_set():
                    return
                if self.idle is not None:
                    self.idle()
                continue
            if sample is None:
                return
            with self.svc.guard("write"):  # one bad message must not stop the recording
                self.handler(str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes(), recv_ns)
            with self._bytes_lock:
                self.queued_bytes -= size
            self.svc.gauges["queued"] = self.queue.qsize()
            self.svc.gauges["queued_mb"] = self.queued_bytes / 1e6

    def close(self, drain_timeout_s: float = 10.0) -> None:
        """Stop subscribing, then let the worker write what is queued."""
        for sub in self._subs:
            sub.undeclare()
        for reader in self._readers:
            reader.join(drain_timeout_s)
        self._subs, self._readers = [], []
        self._done.set()
        self.queue.put((None, 0, 0))
        self._worker.join(drain_timeout_s)
