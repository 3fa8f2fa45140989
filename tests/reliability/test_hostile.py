"""Hostile but well-formed messages (issue 12): each row of the table against one small real
pipeline (synthetic camera, detector, tracker, monitor on a private router).

For each case: the pipeline goes on tracking real frames within a few seconds, every service
stays up with its private memory (RSS less shared pages, as in test_malformed) grown by at most
50 MB, and the counter for that case moves.
"""

from __future__ import annotations

import json
import socket
import subprocess
import time
import urllib.request

import cv2
import numpy as np
import pytest
import zenoh

from shared import messages as m
from shared.procs import free_port
from tests import samples
from tests.harness import Mesh, visionmesh
from tests.reliability.test_malformed import memory_mb, wait_until
from tests.unit.test_frame_bounds import forged_size

RSS_GROWTH_MB = 50.0
RESUME_S = 5.0


class Pipeline:
    def __init__(self, mesh: Mesh, shared_data):
        self.mesh = mesh
        self.http = free_port()
        model = str(shared_data / "models" / "yolox_nano.onnx")
        self.procs = {
            "monitor": mesh.start(
                "monitor", "monitor", "--instance", "mon", "--http", f"127.0.0.1:{self.http}", "--stats-log-s", "0"
            ),
            "tracker": mesh.start("tracker", "tracker", "--instance", "trk"),
            "detector": mesh.start("detector", "detector", "--instance", "det", "--model", model, "--threads", "1"),
            "camera": mesh.start(
                "camera", "camera", "--camera-id", "cam0", "--source", "synthetic:320x240", "--fps", "5"
            ),
        }
        for service, instance in (("monitor", "mon"), ("tracker", "trk"), ("detector", "det"), ("camera", "cam0")):
            mesh.wait_ready(service, instance, timeout=60, proc=self.procs[service])
        self.tracks = mesh.session.declare_subscriber("vm/cam0/tracks", zenoh.handlers.RingChannel(1))
        self.pubs: dict[str, zenoh.Publisher] = {}
        self.latest_seq()  # tracking works before any attack

    def put(self, key: str, payload: bytes, encoding: str | None = None, attachment: bytes | None = None):
        pub = self.pubs.get(key)
        if pub is None:
            pub = self.pubs[key] = self.mesh.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
            )
        pub.put(payload, encoding=zenoh.Encoding(encoding) if encoding else None, attachment=attachment)

    def send(self, key: str, msg: m.Message, attachment: bytes | None = None) -> None:
        self.put(key, m.encode(msg), type(msg).wire_encoding(), attachment)

    def latest_seq(self, after: int = -1, timeout: float = 30.0) -> int:
        """The seq of a real camera frame tracked after ``after``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            sample = self.tracks.try_recv()
            if sample is not None:
                seq = m.decode(sample.payload.to_bytes(), m.Tracks).seq
                if after < seq < 2**32:
                    return seq
            time.sleep(0.02)
        raise AssertionError(f"no tracks after seq {after} within {timeout} s\n{self.logs()}")

    def counters(self, service: str) -> dict[str, int]:
        instance = {"monitor": "mon", "tracker": "trk", "detector": "det", "camera": "cam0"}[service]
        return self.mesh.stats(service, instance).counters

    def memory(self) -> dict[str, float]:
        return {name: memory_mb(p)[1] for name, p in self.procs.items()}

    def logs(self) -> str:
        return "\n".join(f"--- {n}\n{p.log_tail(1500)}" for n, p in self.procs.items())

    def http_get(self, path: str, host: str | None = None) -> tuple[int, bytes]:
        request = urllib.request.Request(f"http://127.0.0.1:{self.http}{path}")
        if host:
            request.add_header("Host", host)
        try:
            with urllib.request.urlopen(request, timeout=10) as reply:
                return reply.status, reply.read()
        except urllib.error.HTTPError as exc:
            return exc.code, exc.read()


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory, shared_data):
    mesh = Mesh(tmp_path_factory.mktemp("hostile"))
    try:
        yield Pipeline(mesh, shared_data)
    finally:
        mesh.close()


@pytest.fixture
def attack(pipeline):
    """Around one case: memory and tracking before; after, all alive, memory bounded, tracking
    resumed within RESUME_S. Yields the counters before, as ``{service: counters}``."""
    before_mem = pipeline.memory()
    before = {s: pipeline.counters(s) for s in ("monitor", "tracker", "detector")}
    yield before
    for name, proc in pipeline.procs.items():
        assert proc.alive(), f"{name} died:\n{proc.log_tail(3000)}"
    seq = pipeline.latest_seq()
    pipeline.latest_seq(after=seq, timeout=RESUME_S)
    grown = {n: round(v - before_mem[n], 1) for n, v in pipeline.memory().items()}
    print(f"private memory growth MB: {grown}")
    assert all(g <= RSS_GROWTH_MB for g in grown.values()), grown
    for name, proc in pipeline.procs.items():
        assert "Traceback" not in proc.log(), f"{name}:\n{proc.log_tail(3000)}"


def moved(before: dict, after: dict, *names: str) -> int:
    return sum(after.get(n, 0) - before.get(n, 0) for n in names)


def counted(pipeline, attack, service: str, counter: str, at_least: int = 1, timeout: float = 10.0) -> None:
    """Wait until ``service`` has counted ``at_least`` more ``counter`` than before the attack."""
    wait_until(
        lambda: moved(attack[service], pipeline.counters(service), counter) >= at_least,
        timeout,
        f"{service} to count {at_least} {counter}",
    )


def tiny_frame(**fields) -> m.Frame:
    """A 2x2 mono8 frame of camera cam0, seq 1, taken now; ``fields`` set any other."""
    values = dict(camera_id="cam0", seq=1, stamp_ns=time.time_ns(), width=2, height=2, encoding="mono8")
    return m.Frame(**{**values, "data": memoryview(b"\0" * 4), **fields})


def detections(camera: str, seq: int, boxes: int = 1, stamp: int | None = None, **kw) -> m.Detections:
    stamp = stamp or time.time_ns()
    det = samples.person([10.0, 10.0, 60.0, 120.0], 0.9)
    header = {"width": 320, "height": 240, "model": "fz", "instance": kw.get("instance", "fz"), "publish_ns": stamp}
    return samples.detections([det] * boxes, camera, seq, stamp, **header)


def event(camera: str, track_id: int, label: str = "person", thumbnail: bytes = b"") -> m.TrackEvent:
    fields = {"tracker": "evil#1", "label": label, "best_score": 0.5, "thumbnail_jpeg": thumbnail}
    return samples.event("new", track_id, camera, 1, time.time_ns(), **fields)


def raw_payload(msg: m.Message, **fields) -> bytes:
    """``msg`` re-encoded with ``fields`` replaced, past the constructor (values the schema refuses)."""
    import msgspec

    d = msgspec.to_builtins(msg, enc_hook=lambda o: bytes(o))
    d.update(fields)
    return msgspec.msgpack.encode(d)


def header(seq: int, stamp: int | None = None, stream: str = "") -> bytes:
    return m.encode_header(m.FrameHeader(seq, stamp or time.time_ns(), "", stream))


def test_long_camera_id(pipeline, attack):
    long_id = "x" * 70_000
    frame = tiny_frame()
    pipeline.put("vm/evil/frame", raw_payload(frame, camera_id=long_id), m.Frame.wire_encoding(), header(1))
    pipeline.put(
        "vm/cam0/detections", raw_payload(detections("cam0", 1), camera_id=long_id), m.Detections.wire_encoding()
    )
    counted(pipeline, attack, "tracker", "decode_errors")
    counted(pipeline, attack, "monitor", "decode_errors")
    counted(pipeline, attack, "detector", "decode_errors")


def test_empty_camera_id(pipeline, attack):
    frame = tiny_frame(assignee="det")
    pipeline.put("vm/evil/frame", raw_payload(frame, camera_id=""), m.Frame.wire_encoding(), header(1))
    pipeline.put("vm/cam0/detections", raw_payload(detections("cam0", 1), camera_id=""), m.Detections.wire_encoding())
    counted(pipeline, attack, "detector", "decode_errors")
    counted(pipeline, attack, "tracker", "decode_errors")


def _monitor_stage(pipeline, stage: str) -> dict:
    return json.loads(pipeline.http_get("/api/stats")[1])["cameras"]["cam0"]["stages"][stage]


def test_seq_2_63(pipeline, attack):
    """A forged header and Detections with seq 2^63 in the camera's own run (its stream id is in
    every header): the monitor and the tracker start a new segment (counted in seq_jumps) and go
    on counting and tracking the real frames."""
    stream = pipeline.mesh.stats("camera", "cam0").info["stream"]
    pipeline.put("vm/cam0/header", header(2**63, stream=stream))
    forged = detections("cam0", 2**63)
    forged.stream = stream
    pipeline.send("vm/cam0/detections", forged)
    wait_until(lambda: _monitor_stage(pipeline, "frame")["seq_jumps"] >= 2, 10, "frame seq jumps")
    wait_until(lambda: _monitor_stage(pipeline, "detections")["seq_jumps"] >= 2, 10, "detection seq jumps")
    frames = _monitor_stage(pipeline, "frame")["frames"]
    wait_until(lambda: _monitor_stage(pipeline, "frame")["frames"] > frames + 3, 10, "frames counted again")


def test_10000_boxes_for_an_invented_camera(pipeline, attack):
    """More boxes than the schema allows: refused at decode, counted."""
    payload = raw_payload(
        detections("invented", 1),
        detections=[{"class_id": 0, "label": "p", "score": 0.5, "box": [1, 1, 2, 2]}] * 10_000,
    )
    for _seq in range(3):
        pipeline.put("vm/invented/detections", payload, m.Detections.wire_encoding())
    counted(pipeline, attack, "tracker", "decode_errors", 3, 20)


def test_max_boxes_for_an_invented_camera(pipeline, attack):
    for seq in range(3):
        pipeline.send("vm/invented2/detections", detections("invented2", seq, boxes=m.MAX_OBJECTS))
    counted(pipeline, attack, "tracker", "detections_cut", 1, 20)


def test_300_invented_cameras(pipeline, attack):
    """Headers, frames, detections and events of 300 cameras nobody runs: the monitor keeps at
    most --max-cameras (64) and counts the rest."""
    image = np.zeros((136, 160, 3), np.uint8).tobytes()  # 64 KB frames
    for i in range(300):
        cam = f"inv{i}"
        for seq in range(8):
            frame = m.Frame(
                camera_id=cam,
                seq=seq,
                stamp_ns=time.time_ns(),
                width=160,
                height=136,
                encoding="bgr8",
                data=memoryview(image),
            )
            pipeline.send(f"vm/{cam}/frame", frame, attachment=header(seq))
            pipeline.put(f"vm/{cam}/header", header(seq))
        pipeline.send(f"vm/{cam}/detections", detections(cam, 0))
    counted(pipeline, attack, "monitor", "cameras_refused", 200, 30)
    cameras = json.loads(pipeline.http_get("/api/stats")[1])["cameras"]
    assert len(cameras) <= 64, len(cameras)


def test_300_invented_cameras_tracker(pipeline, attack):
    for i in range(300):
        pipeline.send(f"vm/trk{i}/detections", detections(f"trk{i}", 0))
    counted(pipeline, attack, "tracker", "cameras_refused", 200, 30)


def test_16384_square_jpeg(pipeline, attack):
    _, small = cv2.imencode(".jpg", np.zeros((64, 64, 3), np.uint8))
    bomb = forged_size(small.tobytes(), 16384, 16384)
    frame = m.Frame(
        camera_id="bomb",
        seq=1,
        stamp_ns=time.time_ns(),
        width=16384,
        height=16384,
        encoding="jpeg",
        data=memoryview(bomb),
    )
    pipeline.send("vm/bomb/frame", frame, attachment=header(1))
    wait_until(
        lambda: moved(attack["detector"], pipeline.counters("detector"), "decode_errors", "frames_too_large") >= 1,
        10,
        "the detector to refuse the JPEG",
    )


def test_big_thumbnails_then_get_events(pipeline, attack):
    """Thumbnails over the schema's 1 MiB are refused at decode; at the limit they are not kept
    (over --max-thumbnail-kb); /api/events stays small."""
    for i in range(100):
        pipeline.put(
            "vm/cam0/events",
            raw_payload(event("cam0", 10_000 + i), thumbnail_jpeg=b"\xff" * 2_000_000),
            m.TrackEvent.wire_encoding(),
        )
    for i in range(100):
        pipeline.send("vm/cam0/events", event("cam0", 20_000 + i, thumbnail=b"\xff" * m.MAX_THUMBNAIL_BYTES))
    counted(pipeline, attack, "monitor", "decode_errors", 100, 30)
    counted(pipeline, attack, "monitor", "thumbnails_dropped", 100, 30)
    status, body = pipeline.http_get("/api/events")
    assert status == 200 and len(body) < 16 * 2**20, len(body)


def test_label_and_instance_spam(pipeline, attack):
    for i in range(1000):
        pipeline.send("vm/cam0/events", event("cam0", 30_000 + i, label=f"spam{i}"))
        pipeline.send(
            f"vm/svc/detector/spam{i}/status",
            samples.status("detector", f"spam{i}", "ready", time.time_ns(), started_ns=1),
        )
    counted(pipeline, attack, "monitor", "labels_capped", 1, 30)
    counted(pipeline, attack, "monitor", "services_refused", 1, 30)
    metrics = pipeline.http_get("/metrics")[1].decode()
    labels = {line.split('label="')[1].split('"')[0] for line in metrics.splitlines() if 'label="' in line}
    stats = json.loads(pipeline.http_get("/api/stats")[1])
    assert len(labels) <= 201 and len(stats["services"]) <= 256, (len(labels), len(stats["services"]))


def test_deeply_nested_echo(pipeline, attack):
    argv = visionmesh(
        "echo", "vm/deep/raw", "--raw", "--count", "1", "--no-multicast-scouting", "-e", pipeline.mesh.endpoint
    )
    echo = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while echo.poll() is None and time.monotonic() < deadline:
            pipeline.put("vm/deep/raw", b"\x91" * 100_000 + b"\xc0")  # too deep for msgspec
            pipeline.put("vm/deep/raw", b"\x91" * 500 + b"\xc0")  # decodes; printed elided
            time.sleep(0.2)
        out, err = echo.communicate(timeout=10)
    finally:
        if echo.poll() is None:
            echo.kill()
    assert echo.returncode == 0, err[-2000:]
    assert "RecursionError" not in err + out and "Traceback" not in err, err[-2000:]
    assert "nested deeper than 64 levels" in out, out[-500:]


def _raw_http(port: int, request: bytes) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(request)
        return sock.recv(200)


def test_huge_http_url_and_header(pipeline, attack):
    for request in (
        b"GET /" + b"a" * 100_000 + b" HTTP/1.1\r\nHost: localhost\r\n\r\n",
        b"GET / HTTP/1.1\r\nHost: localhost\r\nX-Big: " + b"a" * 100_000 + b"\r\n\r\n",
    ):
        assert _raw_http(pipeline.http, request).startswith(b"HTTP/1.0 400"), request[:40]
    counted(pipeline, attack, "monitor", "http_bad_requests", 2, 10)


def test_foreign_host_header(pipeline, attack):
    status, _ = pipeline.http_get("/api/stats", host="evil.example.com")
    assert status == 421
    assert pipeline.http_get("/api/stats", host=f"localhost:{pipeline.http}")[0] == 200
    counted(pipeline, attack, "monitor", "http_bad_host")
