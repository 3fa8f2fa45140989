"""A live frame's path through the detector service: the shell, in process on a real Zenoh
session, with a stand-in model. Traced call by call, the frame enters each of the service's
parts once, and at most 6 of them (the model and the gate's rules are pure cores, not parts)."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
import zenoh

from services.detector.service import DetectorService, DetectorSettings
from shared import messages as m
from shared.procs import free_port, wait_for
from shared.zsession import closed_config
from tests.detector.fakes import FakeModel, frame

PARTS = {
    f"services/detector/{name}.py"
    for name in ("service", "workers", "replicas", "gating", "lossless_credits", "publish", "localize")
}
ROOT = Path(__file__).resolve().parents[2]


def _part(code) -> str | None:
    try:
        rel = Path(code.co_filename).resolve().relative_to(ROOT).as_posix()
    except ValueError:
        return None
    return rel if rel in PARTS else None


class PathTracer:
    """Per thread: each step of a worker, as the list of parts entered from another file."""

    def __init__(self):
        self.steps: list[list[str]] = []
        self._lock = threading.Lock()
        self._local = threading.local()

    def __call__(self, frame_, event, arg):
        if event != "call":
            return None
        code = frame_.f_code
        if code.co_name == "_live_step":  # a worker's step begins: a new path
            self._local.path = []
            with self._lock:
                self.steps.append(self._local.path)
        path = getattr(self._local, "path", None)
        part = _part(code)
        if path is not None and part is not None and (frame_.f_back is None or _part(frame_.f_back.f_code) != part):
            path.append(part)
        return None


@pytest.fixture
def session():
    s = zenoh.open(closed_config(listen=[f"tcp/127.0.0.1:{free_port()}"]))
    yield s
    s.close()


def test_a_live_frame_enters_each_part_once(session):
    settings = DetectorSettings(
        instance="det-path", motion_gate=True, motion_wait_s=0.0, listen=[], multicast_scouting=False
    )
    service = DetectorService(session, settings, FakeModel())
    got: list[m.Detections] = []
    sub = session.declare_subscriber(
        "vm/cam0/detections", lambda s: got.append(m.decode(s.payload.to_bytes(), m.Detections))
    )
    tracer = PathTracer()
    threading.settrace(tracer)
    try:
        service.pool.start()
        f = frame(1)
        service.intake.offer(_sample(f))  # as the frame subscription's callback would
        wait_for(lambda: got, 10, what="the frame's Detections")
    finally:
        threading.settrace(None)  # type: ignore[arg-type]  # None removes the hook
        service.svc.stop_event.set()
        service.pool.join(2)
        sub.undeclare()
        service.close()
    (path,) = [p for p in tracer.steps if "services/detector/publish.py" in p]
    # offer() ran in replicas.py too: the frame waited there, in the newest-wins slot.
    assert path == [
        "services/detector/workers.py",
        "services/detector/replicas.py",
        "services/detector/gating.py",
        "services/detector/publish.py",
        "services/detector/localize.py",
    ], path
    assert len(set(path)) == len(path) <= 6
    assert got[0].seq == 1 and len(got[0].detections) == 1
    assert service.svc.counters["gate_unknown"] == 1


class _Sample:
    def __init__(self, f: m.Frame):
        self.key_expr = f"vm/{f.camera_id}/frame"
        self.payload = zenoh.ZBytes(m.encode(f))
        self.attachment = zenoh.ZBytes(m.encode_header(m.FrameHeader(f.seq, f.stamp_ns, "", f.stream)))
        self.encoding = zenoh.Encoding(m.Frame.wire_encoding())


def _sample(f: m.Frame) -> _Sample:
    return _Sample(f)
