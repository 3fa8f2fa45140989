"""Subscriber handlers beyond zenoh's own: the newest sample per key, across many keys.

zenoh's ``RingChannel(1)`` keeps the newest sample of one subscription. A detector serving
several cameras needs that per camera, or the busiest camera would starve the others, and one
worker must wait on all of them at once. The callback only stores a reference and returns.
"""
from __future__ import annotations

import threading
from collections import OrderedDict


class LatestPerKey:
    def __init__(self):
        self._slots: OrderedDict[str, object] = OrderedDict()
        self._cond = threading.Condition()
        self.replaced = 0
        """Samples overwritten before the worker took them: frames skipped."""

    def __call__(self, sample) -> None:
        key = str(sample.key_expr)
        with self._cond:
            if key in self._slots:
                self.replaced += 1
                del self._slots[key]  # re-insert at the end: round-robin order
            self._slots[key] = sample
            self._cond.notify()

    def take(self, timeout: float | None = None):
        """The pending sample of the key waiting longest, or None on timeout."""
        with self._cond:
            if not self._slots and not self._cond.wait_for(lambda: bool(self._slots), timeout):
                return None
            _, sample = self._slots.popitem(last=False)
            return sample

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()
