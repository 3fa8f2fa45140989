"""The monitor's ``/healthz`` verdict from what it knows of every service and of the frames it
sees. Pure."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable

STALLED_AFTER_S = 5.0
"""A live service whose Status heartbeat (about once a second) is this old is stalled."""
NO_DETECTOR_AFTER_S = 5.0
"""Frames that keep coming this long with no detector anywhere make the pipeline unhealthy."""
FINISHED = ("end_of_stream",)
"""A service that left after saying this ended its work (a finite camera); it is not down.
One stopped (state "stopping") is down: nothing takes its place."""


class FramesWaiting:
    """Since when frames have been coming with no detector to take them.

    Fed with every frame header (``on_frame``) and every sign of a detector (``on_detector``:
    its Detections, Status or liveliness); ``waiting_s`` is how long frames have kept coming
    since the last sign, while they still come."""

    def __init__(self, max_cameras: int = 64):
        self.max_cameras = max_cameras
        self.since_ns: int | None = None
        self.last_ns = 0
        self.cameras: dict[str, None] = {}  # the cameras whose frames wait, oldest first

    def on_frame(self, camera_id: str, now_ns: int) -> None:
        if self.since_ns is None:
            self.since_ns = now_ns
        self.last_ns = now_ns
        if camera_id not in self.cameras and len(self.cameras) < self.max_cameras:
            self.cameras[camera_id] = None

    def on_detector(self) -> None:
        self.since_ns = None
        self.cameras.clear()

    def waiting_s(self, now_ns: int, still_coming_s: float = STALLED_AFTER_S) -> float:
        """Seconds frames have waited (0.0 when none wait, or none came for ``still_coming_s``)."""
        if self.since_ns is None or (now_ns - self.last_ns) / 1e9 > still_coming_s:
            return 0.0
        return max(0.0, (now_ns - self.since_ns) / 1e9)


def problems(
    states: Iterable, now_ns: int, stalled_after_s: float = STALLED_AFTER_S, waiting: FramesWaiting | None = None
) -> list[str]:
    """One reason per unhealthy stage, [] when every stage is fine.

    ``states`` are the monitor's ServiceState records (service, instance, up, changed_ns,
    last_status). A stage is down when every instance of it that was seen has gone without
    saying it finished; an instance is stalled when it holds its token but its heartbeat is
    older than ``stalled_after_s``; one in ``state: error`` says why (``info["error"]``), live or
    gone. An instance still starting
    (``state == "starting"``, with ``info["starting"]``) is not healthy yet, never down. With ``waiting``: frames that
    keep coming for ``NO_DETECTOR_AFTER_S`` while no detector was ever seen."""
    by_service: dict[str, list] = {}
    for st in states:
        by_service.setdefault(st.service, []).append(st)
    reasons = []
    for service, instances in sorted(by_service.items()):
        reasons += _stage_problems(service, instances, now_ns, stalled_after_s)
    if waiting is not None and "detector" not in by_service:
        waited = waiting.waiting_s(now_ns)
        if waited > NO_DETECTOR_AFTER_S:
            names = list(waiting.cameras)
            cameras = ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")
            reasons.append(f"frames waiting with no detector for {waited:.0f} s ({cameras})")
    return reasons


def _stage_problems(service: str, instances: list, now_ns: int, stalled_after_s: float) -> list[str]:
    conditions = [(st, _condition(st, now_ns, stalled_after_s)) for st in instances]
    reasons = [
        f"{service} {st.instance} is starting" + _said(st.last_status.info.get("starting"))
        for st, c in conditions
        if c == "starting"
    ]
    gone = [st for st, c in conditions if c == "gone"]
    if gone and all(c in ("gone", "finished") for _, c in conditions):
        last = max(gone, key=_left_ns)
        ago = max(0.0, (now_ns - _left_ns(last)) / 1e9)
        reasons.append(f"{service} is down ({last.instance} left {ago:.0f} s ago)")
    for st, c in conditions:
        status = st.last_status
        if status is None or c == "starting":
            continue
        age = (now_ns - status.stamp_ns) / 1e9
        if status.state == "error":  # live, or gone after saying why (a full state folder: exit 70)
            reasons.append(f"{service} {st.instance} is in error" + _said(error_of(status)))
        elif c == "live" and age > stalled_after_s:
            reasons.append(f"{service} {st.instance} is stalled (no heartbeat for {age:.0f} s)")
    return reasons


def _condition(st, now_ns: int, stalled_after_s: float) -> str:
    """``starting`` (its recent heartbeat says so: model loading, tracker warming; token or not),
    ``live`` (it holds its token, or never had one but heartbeats: one that failed before it was
    ready), ``finished`` (gone after its end of stream) or ``gone``. A starting one whose
    heartbeat stopped never came up: gone."""
    status = st.last_status
    fresh = status is not None and (now_ns - status.stamp_ns) / 1e9 <= stalled_after_s
    if fresh and status.state == "starting":
        return "starting"
    if st.up or (fresh and st.appearances == 0 and status.state == "error"):
        return "live"
    if status is not None and status.state in FINISHED:
        return "finished"
    return "gone"


def error_of(status) -> str:
    """What a Status in ``state: error`` says is wrong: ``info["error"]`` (``"state folder full:
    <path>: <strerror>"``...), else the last error a guard caught."""
    return status.info.get("error") or status.info.get("last_error", "")


def _said(phrase: str | None) -> str:
    return f": {phrase}" if phrase else ""


def _left_ns(st) -> int:
    """When it went: its token's withdrawal, or (one that never had a token) its last heartbeat."""
    return st.changed_ns or (st.last_status.stamp_ns if st.last_status is not None else 0)


class HealthCheck:
    """``reasons()``: why /healthz is 503 now ([] when healthy); ``lock`` guards what it reads."""

    def __init__(
        self,
        services,
        waiting: FramesWaiting,
        lock: threading.Lock,
        clock: Callable[[], int] = time.time_ns,
    ):
        self.services, self.waiting, self.lock, self.clock = services, waiting, lock, clock

    def reasons(self) -> list[str]:
        with self.lock:
            return problems(self.services.by_key.values(), self.clock(), waiting=self.waiting)
