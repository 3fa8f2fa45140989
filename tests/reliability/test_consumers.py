"""Lossless consumers that misbehave: greedy, stuck, silent, or none at all.

A real camera, detector and tracker run on a private router; the misbehaving consumer is the
test's own, written from the protocol (a liveliness token, Credits, a frame key of its own). The
run must finish with every frame tracked once, or stop within its timeout; never hang.
"""

import threading
import time

import pytest
import zenoh

from shared import messages as m
from tests.harness import Proc, free_port, visionmesh

FRAMES = 40


class FakeConsumer:
    """Takes frames on its own key and credits them as ``credit()`` says, finishing none."""

    def __init__(self, session, name: str, credit, silent_after: int | None = None):
        self.name = name
        self.received: list[int] = []
        self.stream = ""
        self._credit = credit
        self._token = session.liveliness().declare_token(f"vm/svc/tool/{name}")
        self._sub = session.declare_subscriber(f"vm/cam0/frame/{name}", self._on_frame)
        self._pub = session.declare_publisher("vm/cam0/credit")
        self._stop = threading.Event()
        self._silent_after = silent_after
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _on_frame(self, sample) -> None:
        frame = m.decode(sample.payload.to_bytes(), m.Frame)
        self.stream = frame.stream
        self.received.append(frame.seq)

    def _send(self) -> None:
        free = self._credit(len(self.received))
        self._pub.put(
            m.encode(
                m.Credit(
                    camera_id="cam0", consumer=self.name, free=free, stream=self.stream, received=len(self.received)
                )
            ),
            encoding=zenoh.Encoding(m.Credit.wire_encoding()),
        )

    def _loop(self) -> None:
        while not self._stop.wait(0.2):
            if self._silent_after is None or len(self.received) < self._silent_after:
                self._send()

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self._sub.undeclare()
        self._token.undeclare()


def start_pipeline(mesh, shared_data, with_detector=True):
    procs = {"tracker": mesh.start("tracker", "tracker", "--flow", "lossless", "--instance", "tracker")}
    mesh.wait_ready("tracker", "tracker", proc=procs["tracker"])
    if with_detector:
        procs["detector"] = mesh.start(
            "detector",
            "detector",
            "--instance",
            "det",
            "--flow",
            "lossless",
            "--workers",
            "1",
            "--threads",
            "1",
            "--assets",
            str(shared_data),
        )
        mesh.wait_ready("detector", "det", proc=procs["detector"])
    return procs


def run_camera(mesh, *extra):
    return mesh.start(
        "camera",
        "camera",
        "--camera-id",
        "cam0",
        "--source",
        "synthetic:320x240",
        "--flow",
        "lossless",
        "--max-frames",
        str(FRAMES),
        "--retire-on",
        "tracker",
        "--frame-deadline-s",
        "1",
        *extra,
    )


def tracked(mesh) -> int:
    return mesh.stats("tracker", "tracker").counters.get("tracked.cam0", 0)


@pytest.mark.parametrize("kind", ["greedy", "stuck", "silent"])
def test_a_bad_consumer_does_not_hold_the_run(mesh, shared_data, kind):
    start_pipeline(mesh, shared_data)
    if kind == "greedy":  # claims 1024 free slots and finishes nothing
        fake = FakeConsumer(mesh.session, "greedy", lambda got: 1024)
    elif kind == "stuck":  # takes two frames, then says it has no room
        fake = FakeConsumer(mesh.session, "stuck", lambda got: 2 if got < 2 else 0)
    else:  # silent once it has a frame, its token still there
        fake = FakeConsumer(mesh.session, "silent", lambda got: 2, silent_after=1)
    statuses = []
    sub = mesh.session.declare_subscriber(
        "vm/svc/camera/cam0/status", lambda smp: statuses.append(m.decode(smp.payload.to_bytes(), m.Status))
    )
    try:
        cam = run_camera(mesh)
        assert cam.wait(90) == 0, cam.log()[-3000:]
    finally:
        fake.close()
        sub.undeclare()
    assert tracked(mesh) == FRAMES
    # It never held more than its one worker plus one, and after a missed deadline got no more.
    assert len(fake.received) <= 2, fake.received
    counters = statuses[-1].counters
    assert counters.get("deadline_missed", 0) + counters.get("consumers_expired", 0) >= 1, counters


def test_no_consumer_stops_the_camera_within_its_timeout(mesh, shared_data):
    start_pipeline(mesh, shared_data, with_detector=False)
    t0 = time.monotonic()
    cam = run_camera(mesh, "--no-consumer-timeout-s", "3")
    assert cam.wait(30) == 3, cam.log()[-3000:]
    assert time.monotonic() - t0 < 20
    assert "no detector took frames" in cam.log()


def test_up_without_a_detector_exits_1_and_says_why(shared_data, tmp_path):
    up = Proc(
        "up",
        visionmesh(
            "up",
            "--source",
            "synthetic",
            "--flow",
            "lossless",
            "--no-loop",
            "--camera-args",
            "--max-frames 20",
            "--services",
            "camera,tracker,monitor",
            "--http",
            "",
            "--no-consumer-timeout-s",
            "3",
            "--quiet",
            "--listen",
            f"tcp/127.0.0.1:{free_port()}",
        ),
        tmp_path,
    )
    try:
        assert up.popen.wait(timeout=60) == 1, up.log()[-3000:]
    finally:
        up.stop()
    assert "no detector took frames" in up.log() and "failed for good" in up.log()
