"""The camera's lossless flow: credits out to detectors, acknowledgements back from the tracker.

Each frame goes only to the consumer it is assigned to, on a key of its own
(``<prefix>/<camera>/frame/<consumer>``), and stays in memory until the tracker's Ack retires it
(shared/credits.py has the states). The position is durable: with a state folder, the camera
writes its run id, start time and retired watermark there, and a camera restarted after a crash
resumes that run from the first frame not retired instead of starting again at 0.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from pathlib import Path

import zenoh

from shared import checkpoint
from shared import messages as m
from shared.credits import CreditLedger

log = logging.getLogger("visionmesh.camera")

EXIT_NO_CONSUMER = 3
"""The camera gave up: no consumer took frames for ``no_consumer_timeout_s`` (not restarted)."""
MAX_UNRETIRED = 256
"""Frames held for the tracker before reading more: what a stalled tracker costs in memory."""


class ResumeState:
    """The durable part of a lossless camera run, in ``<state_dir>/camera-<id>.state``.

    A file that cannot be trusted (damaged, or of a layout this version does not read) is moved
    aside with its reason in its name and logged as an error; the camera then starts its run
    afresh. ``note`` says so, for the camera's ``info["resume"]``."""

    def __init__(self, state_dir: str, camera_id: str, source: str):
        self.path = Path(state_dir) / f"camera-{camera_id}.state" if state_dir else None
        self.source = source
        self.saved: tuple[str, int] | None = None
        self.note = ""

    def load(self) -> dict | None:
        if self.path is None:
            return None
        try:
            state = checkpoint.load(self.path)
            if state is not None and not _is_resume_state(state):
                raise checkpoint.StateFileError("not a camera resume state")
        except checkpoint.StateFileError as exc:
            aside = checkpoint.move_aside(self.path, exc.reason)
            self.note = f"corrupt: {exc.reason}; the run starts again at frame 0 (moved to {aside})"
            log.error("camera resume state %s %s", self.path, self.note)
            return None
        if not isinstance(state, dict) or state.get("source") != self.source:
            return None
        return state

    def save(self, stream: str, run_start_ns: int, retired_below: int) -> None:
        """Raises ``checkpoint.StateDiskError`` where the state folder cannot take it."""
        if self.path is None or (stream, retired_below) == self.saved:
            return
        checkpoint.save(
            self.path,
            {"source": self.source, "stream": stream, "run_start_ns": run_start_ns, "retired_below": retired_below},
        )
        self.saved = (stream, retired_below)

    def clear(self) -> None:
        if self.path is None:
            return
        try:
            checkpoint.remove(self.path)
        except checkpoint.StateDiskError as exc:  # the run is over: the next start will say so
            log.error("%s (the finished run's resume state stays)", exc.message)


def _is_resume_state(state: object) -> bool:
    if not isinstance(state, dict):
        return False
    types = {"source": str, "stream": str, "run_start_ns": int, "retired_below": int}
    return all(isinstance(state.get(k), t) for k, t in types.items())


class LosslessSender:
    """Credits, assignment, deadlines and retirement for one camera run."""

    def __init__(self, camera, session: zenoh.Session, resume: ResumeState):
        self.camera = camera
        self.svc = camera.svc
        s = camera.s
        self.s = s
        self.resume = resume
        self.ledger = CreditLedger(camera.stream, s.credit_timeout_s, min_deadline_s=s.frame_deadline_s)
        self.ledger.retired_below = camera.seq  # a resumed run: everything before is retired
        self.cond = threading.Condition()
        self.frames: dict[int, m.Frame] = {}
        self.resend: deque[int] = deque()
        self.pubs: dict[str, zenoh.Publisher] = {}
        self.tokens: dict[str, set[str]] = {}  # service kind -> live instances
        self.tracker_seen = s.retire_on == "tracker"
        self.ended = False
        k = self.svc.keys
        self._subs = [
            session.declare_subscriber(k.credit(s.camera_id), self._on_credit),
            session.declare_subscriber(k.ack(s.camera_id), self._on_ack),
            session.liveliness().declare_subscriber(k.liveliness("*", "*"), self._on_token, history=True),
        ]

    # -- callbacks: bookkeeping only, under the lock --------------------------------------------
    def _on_credit(self, sample: zenoh.Sample) -> None:
        credit = self.svc.decode(sample, m.Credit)
        if credit is None:
            return
        with self.cond:
            self.ledger.on_credit(credit, time.monotonic())
            self._retire_without_tracker()
            self.cond.notify_all()

    def _on_ack(self, sample: zenoh.Sample) -> None:
        ack = self.svc.decode(sample, m.Ack)
        if ack is None:
            return
        with self.cond:
            self.tracker_seen = True
            _, redo = self.ledger.on_ack(ack, time.monotonic())
            for seq in [s for s in self.frames if s < self.ledger.retired_below]:
                del self.frames[seq]
            if redo:
                self.svc.counters["frames_redetected"] += len(redo)
                self._requeue(redo)
            self.ended = self.ended or (ack.ended and ack.retired_below >= self.camera.seq)
            self.svc.gauges["retired_below"] = self.ledger.retired_below
            self.cond.notify_all()
        try:
            self.resume.save(self.camera.stream, self.camera.run_start_ns, self.ledger.retired_below)
        except checkpoint.StateDiskError as exc:  # the position it promised to keep is not kept
            self.svc.info["error"] = exc.message
            self.svc.fatal(exc.message)

    def _on_token(self, sample: zenoh.Sample) -> None:
        try:
            service, instance = self.svc.keys.parse_service(sample.key_expr)
        except ValueError:
            return
        with self.cond:
            live = self.tokens.setdefault(service, set())
            if sample.kind == zenoh.SampleKind.PUT:
                live.add(instance)
            else:
                live.discard(instance)
                self._requeue(self.ledger.drop(instance))
                pub = self.pubs.pop(instance, None)
                if pub is not None:
                    pub.undeclare()
            if service == "tracker" and live:
                self.tracker_seen = True
            self.ledger.set_live(set().union(*(v for k, v in self.tokens.items() if k != "tracker")))
            self.cond.notify_all()

    def _retire_without_tracker(self) -> None:
        """With no tracker in this run at all, a detector's done is as far as frames go."""
        if self.tracker_seen or self.s.retire_on == "tracker":
            return
        for seq in [s for s in self.ledger.detected]:
            del self.ledger.detected[seq]
            self.frames.pop(seq, None)

    def _requeue(self, seqs: list[int]) -> None:
        seqs = [s for s in seqs if s in self.frames and self.ledger.needs_sending(s)]
        if seqs:
            self.svc.counters["frames_resent"] += len(seqs)
            self.resend.extendleft(reversed(seqs))

    def held_frame(self, stream: str, seq: int) -> m.Frame | None:
        """For the snapshot queryable: a frame still held for the tracker."""
        if stream and stream != self.camera.stream:
            return None
        with self.cond:
            return self.frames.get(seq)

    # -- the loop ------------------------------------------------------------------------------
    def _next_resend(self) -> int | None:
        while self.resend:
            seq = self.resend.popleft()
            if seq in self.frames and self.ledger.needs_sending(seq):
                return seq
        return None

    def run(self) -> bool:
        """Send every frame until all are retired; False if no consumer came in time."""
        cam, s = self.camera, self.s
        period = 1.0 / s.fps if s.fps else 0.0
        next_t = time.monotonic()
        exhausted = False
        idle_since = time.monotonic()
        while not self.svc.stop_event.is_set():
            with self.cond:
                now = time.monotonic()
                self._requeue(self.ledger.expire(now))
                self._retire_without_tracker()
                self._update_gauges()
                if self.ledger.usable():
                    idle_since = now
                    self.svc.info.pop("waiting", None)
                elif now - idle_since > 1.0:
                    self.svc.info["waiting"] = "a detector"
                    self.svc.warn.warning("consumer", f"waiting for a detector ({now - idle_since:.0f} s)")
                    if now - idle_since > s.no_consumer_timeout_s:
                        log.error("no detector took frames for %.0f s: giving up", s.no_consumer_timeout_s)
                        return False
                consumer = self.ledger.pick()
                seq = self._next_resend() if consumer is not None else None
                full = self.ledger.unretired() >= MAX_UNRETIRED
                if exhausted and seq is None and not self.resend and not self.frames:
                    if not cam.run_over:
                        return True
                    cam.next_run()  # a loop: every frame of the last run is retired
                    self._start_run()
                    exhausted = False
                    continue
                if consumer is None or (seq is None and (exhausted or full)):
                    self.cond.wait(0.05)
                    continue
                frame = self.frames[seq] if seq is not None else None
            if frame is None:
                if period and cam.sleep_until(next_t):
                    return True
                next_t = max(next_t + period, time.monotonic() - period)
                img = cam.read()
                if img is None:
                    exhausted = True
                    continue
                frame = cam.make_frame(img)
                with self.cond:
                    self.frames[frame.seq] = frame
            with self.cond:
                if consumer not in self.ledger.consumers:  # it left while we were reading
                    self.resend.appendleft(frame.seq)
                    continue
                frame.assignee = consumer
                self.ledger.assign(consumer, frame.seq, time.monotonic())
            self._publish(consumer, frame)
        return True

    def _start_run(self) -> None:
        """Under the lock: a new camera run, counted afresh (credits about the old run count nothing)."""
        live = self.ledger.live
        self.ledger = CreditLedger(self.camera.stream, self.s.credit_timeout_s, min_deadline_s=self.s.frame_deadline_s)
        if live is not None:
            self.ledger.set_live(live)
        self.resend.clear()

    def _publish(self, consumer: str, frame: m.Frame) -> None:
        pub = self.pubs.get(consumer)
        if pub is None:
            pub = self.pubs[consumer] = self.svc.publisher(
                self.svc.keys.assigned_frame(self.s.camera_id, consumer), m.Frame, lossless=True
            )
        self.camera.publish(frame, pub)

    def _update_gauges(self) -> None:
        g, st = self.svc.gauges, self.ledger.stats
        g["in_flight"] = self.ledger.in_flight()
        g["unretired"] = self.ledger.unretired()
        g["frames_held"] = len(self.frames)
        c = self.svc.counters
        c["deadline_missed"], c["consumers_expired"] = st.deadline_missed, st.consumers_expired
        c["frames_redetected_waiting"] = st.redetect

    def wait_ended(self, timeout_s: float) -> None:
        """After the end of stream: wait until the tracker has ended this run's tracks (so that a
        tracker restarted now still learns of the end from our heartbeat), if there is one."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while (
                self.tracker_seen
                and not self.ended
                and not self.svc.stop_event.is_set()
                and time.monotonic() < deadline
            ):
                self.cond.wait(0.1)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        for pub in self.pubs.values():
            pub.undeclare()
