"""/healthz when frames wait with no detector, and /metrics as the server sends it (#29): the
skipped frames of a live detector, and the content type that docs/http-api.md names."""

from __future__ import annotations

import json
import re
import urllib.request

from prometheus_client.parser import text_string_to_metric_families

from services.monitor.health import NO_DETECTOR_AFTER_S, FramesWaiting, problems
from services.monitor.metrics import Metrics
from services.monitor.web import WebServer
from shared.procs import wait_for
from tests import samples
from tests.harness import REPO, free_port
from tests.integration.test_monitor_http import get

S = 1_000_000_000


def test_frames_that_keep_coming_with_no_detector_are_unhealthy():
    waiting = FramesWaiting()
    for t in range(0, 13):
        waiting.on_frame("cam0", t * S)
    assert problems([], 12 * S, waiting=waiting) == ["frames waiting with no detector for 12 s (cam0)"]
    assert problems([], 4 * S, waiting=FramesWaiting()) == []
    assert problems([], 30 * S, waiting=waiting) == []  # the frames stopped coming: nothing waits
    waiting.on_frame("cam0", 31 * S)
    waiting.on_detector()  # a Detections came
    assert problems([], 40 * S, waiting=waiting) == []


def test_a_live_detectors_skipped_frames_fill_the_counter():
    """Live flow without the gate: the detector counts its replaced frames in one total."""
    metrics = Metrics()
    metrics.service_status(
        samples.status("detector", "d0", "ready", 1, host="elsewhere", counters={"frames_skipped": 1697})
    )
    families = {f.name: f for f in text_string_to_metric_families(metrics.exposition().decode())}
    (sample,) = families["visionmesh_frames_skipped"].samples
    assert sample.value == 1697 and sample.labels == {"camera": "", "service": "detector", "instance": "d0"}


class _Source:
    def __init__(self):
        self.metrics = Metrics()

    def snapshot(self):
        return {}

    def recent_events(self):
        return []

    def latest_jpeg(self, _camera_id):
        return None


def test_metrics_content_type_is_the_one_the_docs_name():
    server = WebServer(_Source(), "127.0.0.1", 0)
    server.start()
    try:
        with urllib.request.urlopen(server.url + "metrics", timeout=5) as reply:
            sent = reply.headers["Content-Type"]
    finally:
        server.stop()
    doc = (REPO / "docs" / "http-api.md").read_text()
    named = re.search(r"sent as `Content-Type: ([^`]+)`", doc)
    assert named and named.group(1) == sent, (named, sent)
    assert "version=0.0.4" not in doc


def test_healthz_says_frames_wait_with_no_detector_until_one_comes(mesh, shared_data):
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    monitor = mesh.start("monitor", "monitor", "--http", f"127.0.0.1:{port}", "--no-dashboard")
    camera = mesh.start("camera", "camera", "--source", "synthetic:160x120", "--fps", "10")
    mesh.wait_ready("camera", "cam0", proc=camera)
    mesh.wait_ready("monitor", "*", proc=monitor)  # ready once it serves HTTP

    def waiting_reason():
        code, body = get(url + "healthz")
        reasons = json.loads(body).get("reasons", []) if code == 503 else []
        return next((r for r in reasons if r.startswith("frames waiting with no detector for ")), None)

    reason = wait_for(waiting_reason, 60, step=0.2, what="the no-detector reason", procs=[monitor, camera])
    waited = float(re.match(r"frames waiting with no detector for (\d+) s \(cam0\)$", reason).group(1))
    assert waited >= NO_DETECTOR_AFTER_S  # said in whole seconds
    mesh.start("detector", "detector", "--instance", "detector-0", "--assets", str(shared_data))
    wait_for(lambda: get(url + "healthz")[0] == 200, 60, step=0.2, what="healthy once a detector came", procs=[monitor])
