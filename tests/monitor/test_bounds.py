"""Per-peer state in the monitor is bounded and what is cut is counted (#26): bounded maps that
evict (``evicted.<what>``), refused cameras and services, and one validation boundary for HTTP
requests (``rejected.http.<reason>``). The last test floods a real monitor process with 1,000
invented cameras, several times over."""

from __future__ import annotations

import urllib.error
import urllib.request
from pathlib import Path

import msgspec
import zenoh

from services.monitor.limits import BoundedMap
from services.monitor.metrics import Metrics
from services.monitor.stats import Services
from services.monitor.web import MAX_URL, check_request
from shared import messages as m
from shared.keys import Keys
from shared.procs import wait_for
from tests import samples
from tests.harness import free_port

ALLOWED = frozenset({"localhost"})
CAMERAS = 1000
RECORDERS = 300
ROUNDS = 6
MAX_GROWTH_MB = 15
"""RSS a bounded monitor may still gain over the later floods (allocator slack)."""


def test_a_bounded_map_evicts_the_least_recently_set_and_counts_it():
    seen: BoundedMap[str, int] = BoundedMap(2)
    seen["a"], seen["b"] = 1, 2
    seen["a"] = 3  # set again: now the newest
    seen["c"] = 4
    assert dict(seen) == {"a": 3, "c": 4} and seen.evicted == 1
    seen.setdefault("d", 5)
    assert list(seen) == ["c", "d"] and seen.evicted == 2


def test_an_evicted_service_takes_its_series_with_it():
    metrics = Metrics()
    services = Services(cap=1, ttl_s=1.0, on_evict=metrics.forget_service)
    services.on_token("detector", "old", True, 0)
    metrics.up.labels("detector", "old").set(1)
    metrics.restarts.labels("detector", "old").set(0)
    services.on_token("detector", "old", False, 0)
    services.on_token("detector", "new", True, int(5e9))
    assert services.evicted == 1 and ("detector", "new") in services.by_key
    assert b'instance="old"' not in metrics.exposition()


def test_forged_detector_counters_add_no_series_for_unknown_cameras():
    metrics = Metrics()
    counters = {f"frames_gate_skipped.spam{i}": 1 for i in range(5000)} | {"frames_gate_skipped.cam0": 7}
    metrics.service_status(samples.status("detector", "d", host="elsewhere", counters=counters), {"cam0"})
    assert metrics.exposition().count(b"spam") == 0 and b'camera="cam0"' in metrics.exposition()


def test_every_request_passes_one_check():
    def refused(method="GET", path="/api/stats", host="localhost", routed=True, camera=None):
        verdict = check_request(method, path, host, ALLOWED, routed, camera)
        return verdict[1] if verdict else None

    assert refused() is None and refused(path="/api/frame/cam0.jpg", camera="cam0") is None
    assert refused(host="evil.example") == "bad_host"
    assert refused(method="POST") == "bad_method"
    assert refused(path="/?" + "x" * MAX_URL) == "too_long"
    assert refused(path="/nope", routed=False) == "not_found"
    assert refused(path="/api/frame/a*b.jpg", camera="a*b") == "bad_camera"


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for {pid}")


def _flood(session: zenoh.Session, keys: Keys, round_: int) -> None:
    """Each of 1,000 invented cameras: a frame header, a Detections, a new event, and a line
    in a tracker's and a detector's Status; and 300 invented recorders (service instances too)."""
    cams = [f"spam{round_}-{i}" for i in range(CAMERAS)]

    # Blocking, not dropping: the test waits for the last of them, however loaded the machine.
    block = zenoh.CongestionControl.BLOCK

    def put(key: str, msg) -> None:
        session.put(key, m.encode(msg), encoding=zenoh.Encoding(type(msg).wire_encoding()), congestion_control=block)

    for i, cam in enumerate(cams):
        header = msgspec.msgpack.encode(m.FrameHeader(seq=i, stamp_ns=i))  # as a camera sends it
        session.put(keys.header(cam), header, congestion_control=block)
        put(keys.detections(cam), samples.detections([], camera_id=cam, seq=i))
        put(keys.events(cam), samples.event("new", i, camera_id=cam, tracker=f"spam{round_}#1", event_id=i))
    tracker = {f"tracked.{c}": 1 for c in cams} | {f"unique.{c}.person": 1 for c in cams}
    put(keys.status("tracker", "spam-tracker"), samples.status("tracker", "spam-tracker", counters=tracker))
    detector = {f"frames_gate_skipped.{c}": 1 for c in cams}
    put(keys.status("detector", "spam-detector"), samples.status("detector", "spam-detector", counters=detector))
    for i in range(RECORDERS):
        name = f"spam{round_}-svc{i}"
        put(keys.status("tool", name), samples.status("tool", name, info={"output": "/x", "output_start_ns": "0"}))


def test_a_thousand_invented_cameras_keep_the_monitor_bounded(mesh):
    port = free_port()
    monitor = mesh.start("monitor", "monitor", "--http", f"127.0.0.1:{port}", "--no-dashboard", "--instance", "mon")
    mesh.wait_ready("monitor", "mon", proc=monitor)
    keys = Keys(mesh.prefix)

    def counted(name: str, at_least: int):
        return lambda: mesh.stats("monitor", "mon").counters.get(name, 0) >= at_least

    def flooded(round_: int) -> float:
        """Flood, then wait until the monitor has handled all of it: the invented recorders come
        last, and each past the recorders' bound of 64 is evicted. The monitor's RSS then."""
        _flood(mesh.session, keys, round_)
        done = counted("evicted.recorders", RECORDERS * (round_ + 1) - 64)
        wait_for(done, 120, step=0.5, what=f"flood {round_} handled", procs=[monitor])
        return _rss_mb(monitor.pid)

    sizes = [flooded(round_) for round_ in range(ROUNDS)]
    print(f"monitor RSS after each flood: {', '.join(f'{mb:.1f}' for mb in sizes)} MB")
    # From the second flood on (the first one warms up Zenoh's and the allocator's pools): 4
    # more floods of 1,000 cameras each add about 35 MB each when the cameras are kept (tried
    # with --max-cameras 100000: 204 MB after the second flood, 353 MB after the sixth).
    assert sizes[-1] - sizes[1] < MAX_GROWTH_MB, sizes
    assert mesh.stats("monitor", "mon").counters["cameras_refused"] >= (CAMERAS - 64) * ROUNDS

    # HTTP: each refusal through the one boundary, counted by reason.
    base = f"http://127.0.0.1:{port}"
    for path, method in [("/nope", "GET"), ("/api/frame/a%2Ab.jpg", "GET"), ("/api/stats", "POST")]:
        try:
            urllib.request.urlopen(urllib.request.Request(base + path, method=method), timeout=5)
        except urllib.error.HTTPError:
            pass
    reasons = ("rejected.http.not_found", "rejected.http.bad_camera", "rejected.http.bad_method")
    for reason in reasons:
        wait_for(counted(reason, 1), 30, step=0.5, what=reason, procs=[monitor])
    counters = mesh.stats("monitor", "mon").counters
    print({k: v for k, v in counters.items() if k.startswith(("evicted.", "rejected.", "cameras_", "services_"))})
    assert counters["evicted.camera_counts"] > 0 and counters["evicted.recorders"] > 0
    assert counters["services_refused"] > 0 and counters.get("handler_errors", 0) == 0
    assert monitor.alive()
