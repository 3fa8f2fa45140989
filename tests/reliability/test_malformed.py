"""Every key a service subscribes to gets 10,000 malformed payloads from the test's own session.

Each service must stay up, count what it rejects in ``decode_errors``, keep its memory flat, log
at most a few lines per key, and then handle the next valid message as usual. Publishing uses
CongestionControl.BLOCK and waits for the counters between batches, so nothing is dropped on
the way and the counts can be exact.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import cv2
import psutil
import zenoh

from shared import messages as m
from shared.procs import wait_for
from tests import samples
from tests.reliability.fuzz import Case, Fuzzer

N = 10_000
BATCH = 500
MAX_MB = 1.0
LIMIT = int(MAX_MB * 1024 * 1024)
RSS_GROWTH_MB = 20.0
LOG_INTERVAL_S = 5.0  # shared/service.py RateLimitedLog
COMMON = ("--max-payload-mb", str(MAX_MB), "--log-level", "info")


def memory_mb(proc) -> tuple[float, float]:
    """(RSS, RSS less shared pages). Zenoh maps the publishers' shared-memory segments into
    the receiver, which RSS counts; a leak shows in the private part."""
    info = psutil.Process(proc.pid).memory_info()
    return info.rss / 2**20, (info.rss - info.shared) / 2**20


def counters(mesh, service: str, instance: str) -> dict[str, int]:
    return mesh.stats(service, instance).counters


def wait_until(check, timeout: float = 30.0, what: str = "condition"):
    return wait_for(check, timeout, what=what)


class Flood:
    """Publishes cases key by key in batches, waiting after each for the service to catch up."""

    def __init__(self, mesh, proc, service: str, instance: str):
        self.mesh, self.proc, self.service, self.instance = mesh, proc, service, instance
        self.expected = 0
        self.sent = 0
        self.rss_warm = None
        self.rss_peak = 0.0
        self.started = time.monotonic()
        self.pubs = {}

    def decode_errors(self) -> int:
        return counters(self.mesh, self.service, self.instance).get("decode_errors", 0)

    def publish(self, key: str, case: Case) -> None:
        pub = self.pubs.get(key)
        if pub is None:
            pub = self.pubs[key] = self.mesh.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
            )
        pub.put(
            case.payload, encoding=zenoh.Encoding(case.encoding) if case.encoding else None, attachment=case.attachment
        )

    def send(self, key: str, cases: list[Case], counted, exact: bool = True, pause_s: float = 0.0) -> None:
        """``counted(case)``: whether this service must count the case as a decode error.
        ``pause_s`` after each payload leaves a newest-wins consumer time to take it."""
        for i in range(0, len(cases), BATCH):
            batch = cases[i : i + BATCH]
            for case in batch:
                self.publish(key, case)
                if pause_s:
                    time.sleep(pause_s)
            self.sent += len(batch)
            self.expected += sum(1 for c in batch if counted(c))
            if exact:
                self.settle()
            assert self.proc.alive(), f"{self.proc.name} died:\n{self.proc.log()[-3000:]}"
            mem = memory_mb(self.proc)
            self.rss_peak = max(self.rss_peak, mem[0])
            if self.rss_warm is None and self.sent >= 2000:
                self.rss_warm = mem
        if not exact:
            self.settle(exact=False)

    def settle(self, exact: bool = True, timeout: float = 60.0) -> int:
        """Exact: until the count reaches what was sent; else until it stops moving."""
        if exact:
            wait_until(
                lambda: self.decode_errors() >= self.expected,
                timeout,
                f"{self.service} to count {self.expected} decode errors",
            )
            return self.decode_errors()
        last, stable_since = -1, time.monotonic()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            n = self.decode_errors()
            if n != last:
                last, stable_since = n, time.monotonic()
            elif time.monotonic() - stable_since > 0.3:
                return n
            time.sleep(0.05)
        raise AssertionError(f"{self.service} decode errors never settled")

    def check_memory(self) -> None:
        """Right after the flood, before valid messages start the service's real work."""
        rss, private = memory_mb(self.proc)
        growth = private - self.rss_warm[1]
        print(
            f"{self.service}: {self.sent} payloads in {time.monotonic() - self.started:.1f} s;"
            f" RSS warm {self.rss_warm[0]:.1f} MB, peak {self.rss_peak:.1f} MB, final {rss:.1f} MB;"
            f" private warm {self.rss_warm[1]:.1f} MB, final {private:.1f} MB, growth {growth:+.1f} MB"
        )
        assert growth <= RSS_GROWTH_MB, f"{self.service} private memory grew {growth:.1f} MB"

    def check_logs(self, keys: list[str]) -> None:
        """At most one 'rejected' line per key per interval, plus the first."""
        log = self.proc.log()
        allowed = int((time.monotonic() - self.started) / LOG_INTERVAL_S) + 2
        counts = {key: log.count(f"rejected message on {key}:") for key in keys}
        counts["(frames that do not decode to pixels)"] = log.count("rejected frame ")
        print(f"{self.service}: 'rejected' log lines per key {counts} (allowed {allowed} each)")
        for key, n in counts.items():
            assert n <= allowed, f"{key}: {n} log lines"
        assert "Traceback" not in log, log[-3000:]


def frame_case(frame: m.Frame, assignee: str = "") -> Case:
    header = m.encode_header(m.FrameHeader(frame.seq, frame.stamp_ns, assignee))
    return Case("valid", m.encode(frame), m.Frame.wire_encoding(), None, header, True)


def valid_frame(shared_data: Path, seq: int, assignee: str = "") -> m.Frame:
    image = cv2.resize(cv2.imread(str(shared_data / "images" / "000000000139.jpg")), (320, 240))
    return samples.bgr_frame(image, seq=seq, stamp_ns=time.time_ns(), assignee=assignee)


def detections(seq: int, x: float = 100.0, stamp_ns: int | None = None) -> m.Detections:
    stamp = stamp_ns or time.time_ns()
    person = samples.person([x, 100.0, x + 60, 260.0], 0.9)
    return samples.detections([person], seq=seq, stamp_ns=stamp, model="fz", instance="fz", publish_ns=stamp)


def msg_case(msg: m.Message) -> Case:
    return Case("valid", m.encode(msg), type(msg).wire_encoding(), None)


def subscribe(mesh, key: str):
    return mesh.session.declare_subscriber(key, zenoh.handlers.FifoChannel(1024))


def receive(sub, msg_type, accept, timeout: float = 20.0):
    """The first message on ``sub`` for which ``accept(msg)`` holds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0.01)
            continue
        msg = m.decode(sample.payload.to_bytes(), msg_type, str(sample.encoding), 64 * LIMIT)
        if accept(msg):
            return msg
    raise AssertionError(f"no matching {msg_type.__name__} within {timeout} s")


def test_generator_verdicts_match_the_decoder():
    """The labels the tests count by are what messages.decode (and the pixel decoder) say."""
    from shared.frames import frame_image

    fuzz = Fuzzer(seed=7, max_payload=LIMIT)
    for msg_type in m.MESSAGE_TYPES:
        wrong = {}
        for case in fuzz.cases(msg_type, 2000, headers="mixed"):
            try:
                msg = m.decode(case.payload, msg_type, case.encoding or "zenoh/bytes", LIMIT)
                verdict = None
                if msg_type is m.Frame:
                    try:
                        frame_image(msg)
                    except m.DecodeError:
                        verdict = "pixels"
            except m.DecodeError as exc:
                verdict = "size" if "limit" in str(exc) else "decode"
            if verdict != case.rejected_by:
                wrong[case.label] = verdict
            if msg_type is m.Frame:
                header = m.decode_header(zenoh.ZBytes(case.attachment) if case.attachment else None)
                assert (header is not None) == case.header_ok, case
        assert not wrong, f"{msg_type.__name__}: generator and decoder disagree: {wrong}"


def test_detector_live(mesh, yolox_model, shared_data):
    det = mesh.start(
        "detector", "detector", "--model", str(yolox_model), "--instance", "fz-det", "--threads", "1", *COMMON
    )
    mesh.wait_ready("detector", "fz-det", timeout=60, proc=det)
    flood = Flood(mesh, det, "detector", "fz-det")
    cases = Fuzzer(seed=1, max_payload=LIMIT).cases(m.Frame, N, oversize=6, headers="mixed")
    # Live flow keeps only the newest frame, so some garbage is skipped rather than decoded:
    # every payload is either counted or skipped, and nothing else happens to it.
    flood.send("vm/cam0/frame", cases, counted=lambda c: True, exact=False, pause_s=0.0005)
    flood.check_memory()
    out = subscribe(mesh, "vm/cam0/detections")
    frame_pub = "vm/cam0/frame"
    for seq in range(100_000, 100_010):
        flood.publish(frame_pub, frame_case(valid_frame(shared_data, seq)))
        got = receive(out, m.Detections, lambda d: d.seq == seq)
        c = counters(mesh, "detector", "fz-det")
        if c.get("decode_errors", 0) + c.get("frames_skipped", 0) == N:
            break
        time.sleep(1.1)  # frames_skipped is refreshed once a second, after a processed frame
    print(
        f"detector: decode_errors {c.get('decode_errors', 0)}, skipped {c.get('frames_skipped', 0)},"
        f" detected {c.get('frames_detected', 0)}; valid frame {got.seq}: {len(got.detections)} boxes"
    )
    assert c.get("decode_errors", 0) + c.get("frames_skipped", 0) == N, c
    assert c.get("decode_errors", 0) > 0, c
    assert "person" in {d.label for d in got.detections}, got.detections
    flood.check_logs(["vm/cam0/frame"])


def test_detector_lossless_counts_exactly_what_is_assigned_to_it(mesh, yolox_model, shared_data):
    det = mesh.start(
        "detector",
        "detector",
        "--model",
        str(yolox_model),
        "--instance",
        "fz",
        "--flow",
        "lossless",
        "--threads",
        "1",
        *COMMON,
    )
    mesh.wait_ready("detector", "fz", timeout=60, proc=det)
    flood = Flood(mesh, det, "detector", "fz")
    fuzz = Fuzzer(seed=2, max_payload=LIMIT)
    # Every frame on its own key is decoded and counted...
    flood.send("vm/cam0/frame/fz", fuzz.cases(m.Frame, N, oversize=6, headers="valid"), counted=lambda c: True)
    # ... and frames on other keys (the live stream, another consumer's) never reach it.
    unassigned = fuzz.cases(m.Frame, 2000, oversize=2, headers="mixed")
    flood.send("vm/cam0/frame", unassigned, counted=lambda c: False)
    flood.send("vm/cam0/frame/other", unassigned, counted=lambda c: False)
    flood.check_memory()
    assert flood.decode_errors() == N
    out = subscribe(mesh, "vm/cam0/detections")
    flood.publish("vm/cam0/frame/fz", frame_case(valid_frame(shared_data, 7), assignee="fz"))
    got = receive(out, m.Detections, lambda d: d.seq == 7)
    print(
        f"lossless detector: {N} assigned frames counted, {2 * len(unassigned)} on other keys"
        f" never received; valid frame: {len(got.detections)} boxes"
    )
    flood.check_logs(["vm/cam0/frame/fz"])


def test_camera_lossless_credits(mesh):
    cam = mesh.start("camera", "camera", "--source", "synthetic:64x48", "--flow", "lossless", *COMMON)
    mesh.wait_ready("camera", "cam0", proc=cam)
    flood = Flood(mesh, cam, "camera", "cam0")
    flood.send(
        "vm/cam0/credit", Fuzzer(seed=3, max_payload=LIMIT).cases(m.Credit, N, oversize=6), counted=lambda c: True
    )
    flood.check_memory()
    assert flood.decode_errors() == N
    # A valid credit from a live consumer (it has a token) gets a frame, on its own key.
    token = mesh.session.liveliness().declare_token("vm/svc/tool/probe")
    frames = subscribe(mesh, "vm/cam0/frame/probe")
    flood.publish("vm/cam0/credit", msg_case(m.Credit(camera_id="cam0", consumer="probe", free=1)))
    frame = receive(frames, m.Frame, lambda f: f.assignee == "probe")
    token.undeclare()
    print(f"camera: {N} credits rejected; a valid credit got frame {frame.seq}")
    flood.check_logs(["vm/cam0/credit"])


def test_tracker(mesh):
    trk = mesh.start("tracker", "tracker", "--instance", "fz-trk", *COMMON)
    mesh.wait_ready("tracker", "fz-trk", proc=trk)
    flood = Flood(mesh, trk, "tracker", "fz-trk")
    fuzz = Fuzzer(seed=4, max_payload=LIMIT)
    status_key = "vm/svc/camera/fz/status"
    flood.send("vm/cam0/detections", fuzz.cases(m.Detections, N, oversize=6), counted=lambda c: True)
    flood.send(status_key, fuzz.cases(m.Status, N, oversize=6), counted=lambda c: True)
    # Frames only feed thumbnails of cameras it tracks; none yet, so they are never opened.
    flood.send("vm/cam0/frame", fuzz.cases(m.Frame, N, oversize=6, headers="mixed"), counted=lambda c: False)
    flood.check_memory()
    wait_until(lambda: flood.decode_errors() >= 2 * N, 10, f"the tracker to count {2 * N} decode errors")
    assert flood.decode_errors() == 2 * N

    tracks = subscribe(mesh, "vm/cam0/tracks")
    # Now the thumbnail path: frames with valid headers and bad pixels, matching the seqs of
    # valid detections that confirm a track, so the tracker does open them.
    bad_frames = [
        c for c in fuzz.cases(m.Frame, 200, oversize=0, headers="valid") if c.rejected_by in ("decode", "pixels")
    ]
    stamp = time.time_ns()
    for i in range(12):
        bad = bad_frames[i]
        seq = 1000 + i
        attachment = m.encode_header(m.FrameHeader(seq, stamp, ""))
        flood.publish("vm/cam0/frame", Case(bad.label, bad.payload, bad.encoding, bad.rejected_by, attachment, True))
        time.sleep(0.02)
        flood.publish("vm/cam0/detections", msg_case(detections(seq, 100 + 2 * i, stamp + i * 10**8)))
    got = receive(tracks, m.Tracks, lambda t: t.seq == 1011 and len(t.tracks) == 1)
    # A well-formed end-of-stream Status whose info does not parse must not stop the tracker.
    for info in ({"last_seq": "abc"}, {"last_seq": ""}, {"camera_id": "cam0", "last_seq": "1e3"}):
        flood.publish(
            status_key,
            msg_case(samples.status("camera", "fz", "end_of_stream", stamp, host="fz", started_ns=stamp, info=info)),
        )
    # Same session, same priority: the tracker's one inbox has the statuses before this detection.
    flood.publish("vm/cam0/detections", msg_case(detections(1012, 124, stamp + 12 * 10**8)))
    got = receive(tracks, m.Tracks, lambda t: t.seq == 1012)
    assert trk.alive(), trk.log()[-3000:]
    c = counters(mesh, "tracker", "fz-trk")
    print(
        f"tracker: decode_errors {c['decode_errors']} after {3 * N} payloads and 12 bad"
        f" thumbnail frames; track {got.tracks[0].track_id} at seq {got.seq}"
    )
    assert 2 * N + 1 <= c["decode_errors"] <= 2 * N + 12 + 3, c
    flood.check_logs(["vm/cam0/detections", status_key, "vm/cam0/frame"])


def test_monitor(mesh):
    mon = mesh.start("monitor", "monitor", "--instance", "fz-mon", "--http", "", *COMMON)
    mesh.wait_ready("monitor", "fz-mon", proc=mon)
    flood = Flood(mesh, mon, "monitor", "fz-mon")
    fuzz = Fuzzer(seed=5, max_payload=LIMIT)
    status_key = "vm/svc/camera/fz/status"
    streams = [
        ("vm/cam0/detections", m.Detections),
        ("vm/cam0/tracks", m.Tracks),
        ("vm/cam0/events", m.TrackEvent),
        (status_key, m.Status),
    ]
    for key, msg_type in streams:
        flood.send(key, fuzz.cases(msg_type, N, oversize=6), counted=lambda c: True)
    # The monitor receives no frames: it counts them from their headers, published alone.
    frames = fuzz.cases(m.Frame, N, oversize=6, headers="mixed")
    flood.send("vm/cam0/frame", frames, counted=lambda c: False)
    headers = [Case(c.label, c.attachment, "", header_ok=c.header_ok) for c in frames if c.attachment is not None]
    flood.send("vm/cam0/header", headers, counted=lambda c: not c.header_ok)
    flood.check_memory()
    first = flood.decode_errors()
    assert first == flood.expected, (first, flood.expected)
    flood.publish("vm/cam0/detections", msg_case(detections(42)))
    snapshot = wait_until(
        lambda: _monitor_camera(mesh, "cam0", "frames_detected"), 10, "the monitor to count a valid Detections"
    )
    c = counters(mesh, "monitor", "fz-mon")
    print(
        f"monitor: decode_errors {first}; header-valid frames counted in frames_in:"
        f" {_monitor_camera(mesh, 'cam0', 'frames_in')}; valid detections counted: {snapshot}"
    )
    assert snapshot == 1 and c.get("handler_errors", 0) == 0, c
    flood.check_logs([key for key, _ in streams])


def _monitor_camera(mesh, camera: str, field: str):
    for reply in mesh.session.get("vm/monitor/stats", timeout=2.0):
        if reply.ok:
            return json.loads(reply.ok.payload.to_string())["cameras"].get(camera, {}).get(field)
    return None


def test_size_limit_is_checked_before_decoding(mesh):
    """A message that would decode perfectly is still refused when it is over the limit."""
    trk = mesh.start("tracker", "tracker", "--instance", "fz-size", *COMMON)
    mesh.wait_ready("tracker", "fz-size", proc=trk)
    flood = Flood(mesh, trk, "tracker", "fz-size")
    fuzz = Fuzzer(seed=6, max_payload=LIMIT)
    # A Status: the tracker reads cameras' ones, and its counters can make it big yet valid.
    big = Case("oversize_valid", fuzz.oversize_valid(m.Status, 1), m.Status.wire_encoding(), "size")
    assert m.decode(big.payload, m.Status, big.encoding, 2 * LIMIT)  # valid but for its size
    flood.send("vm/svc/camera/big/status", [big] * 5, counted=lambda c: True)
    log = trk.log()
    assert re.search(
        r"rejected message on vm/svc/camera/big/status: payload of \d+ bytes is over the"
        rf" {LIMIT}-byte limit",
        log,
    ), log[-2000:]
    tracks = subscribe(mesh, "vm/cam0/tracks")
    flood.publish("vm/cam0/detections", msg_case(detections(1)))
    receive(tracks, m.Tracks, lambda t: t.seq == 1)
    print(f"size limit: {len(big.payload)}-byte valid Status refused 5/5 by a {LIMIT}-byte limit")
