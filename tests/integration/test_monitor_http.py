"""The monitor's HTTP side against real services: /healthz reasons, Prometheus types, a taken
port, and docs/http-api.md naming every route the server has."""

from __future__ import annotations

import json
import re
import socket
import urllib.error
import urllib.request

from prometheus_client.parser import text_string_to_metric_families

from shared.procs import wait_for
from tests.harness import REPO, free_port


def get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=2) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


def test_healthz_metrics_and_a_taken_port(mesh, shared_data):
    taken = socket.socket()
    taken.bind(("127.0.0.1", free_port()))
    taken.listen(1)
    asked = taken.getsockname()[1]
    try:
        monitor = mesh.start("monitor", "monitor", "--http", f"127.0.0.1:{asked}", "--no-dashboard")
        camera = mesh.start("camera", "camera", "--source", "synthetic:320x240", "--fps", "10")
        detector = mesh.start("detector", "detector", "--instance", "detector-0", "--assets", str(shared_data))
        for service, instance in [("monitor", "*"), ("camera", "cam0"), ("detector", "detector-0")]:
            mesh.wait_ready(service, instance)
        line = wait_for(
            lambda: re.search(r"live page at (http://127\.0\.0\.1:(\d+)/)", monitor.log()),
            30,
            step=0.2,
            what="the page URL in the monitor's output",
        )
        url, port = line.group(1), int(line.group(2))
        assert port != asked and f"port {asked} is taken" in monitor.log()
        wait_for(lambda: get(url + "healthz")[0] == 200, 30, step=0.2, what="healthy")
        families = wait_for(
            lambda: (
                {f.name: f for f in text_string_to_metric_families(get(url + "metrics")[1].decode())}
                if b'process_cpu_seconds_total{instance="detector-0"' in get(url + "metrics")[1]
                else None
            ),
            30,
            step=0.2,
            what="process metrics",
        )
        body = get(url + "metrics")[1].decode()
        assert "_created" not in body
        assert families["visionmesh_service_restarts"].type == "counter"
        assert families["visionmesh_decode_errors"].type == "counter"
        assert families["visionmesh_build_info"].samples[0].labels["version"]
        cpu = {s.labels["instance"]: s.value for s in families["visionmesh_process_cpu_seconds"].samples}
        memory = families["visionmesh_process_resident_memory_bytes"]
        rss = {s.labels["instance"]: s.value for s in memory.samples}
        assert cpu["detector-0"] > 0 and min(rss.values()) > 10e6, rss  # Python with numpy and cv2
        detector.stop()
        _status, reply = wait_for(lambda: (r := get(url + "healthz"))[0] == 503 and r, 30, step=0.2, what="503")
        assert json.loads(reply)["reasons"] == [json.loads(reply)["reasons"][0]]
        assert json.loads(reply)["reasons"][0].startswith("detector is down (detector-0 left")
        assert camera.alive()
    finally:
        taken.close()


def test_http_api_doc_names_every_route():
    from services.monitor.web import WebServer

    server = WebServer(object(), "127.0.0.1", 0)
    routes = {r.resource.canonical for r in server.app().router.routes() if r.method == "GET"}
    doc = (REPO / "docs" / "http-api.md").read_text()
    documented = set(re.findall(r"^### `GET (\S+)`", doc, re.MULTILINE))
    assert documented == routes
