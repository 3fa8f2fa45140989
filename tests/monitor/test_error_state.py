"""A service in ``state: error`` (#26): /healthz is 503 with its reason, ``info["error"]``
(``"state folder full: <path>: <strerror>"``), while it is up and after it has gone."""

from __future__ import annotations

import json
import time

import zenoh

from services.monitor.health import problems
from services.monitor.stats import Services
from services.monitor.table import service_state
from shared import messages as m
from shared.procs import wait_for
from tests import samples
from tests.harness import free_port
from tests.integration.test_monitor_http import get

S = 1_000_000_000
FULL = "state folder full: /var/lib/visionmesh/tracker: No space left on device"


def test_an_error_says_its_reason_while_up_and_once_gone():
    book = Services()
    book.on_token("tracker", "t0", True, 0)
    book.on_status(samples.status("tracker", "t0", "error", 10 * S, info={"error": FULL, "last_error": "older"}))
    assert problems(book.by_key.values(), 10 * S) == [f"tracker t0 is in error: {FULL}"]
    book.on_token("tracker", "t0", False, 11 * S)  # it exits 70 for the supervisor
    assert problems(book.by_key.values(), 13 * S) == [
        "tracker is down (t0 left 2 s ago)",
        f"tracker t0 is in error: {FULL}",
    ]
    (snap,) = book.snapshot()
    assert snap["error"] == FULL and service_state(snap) == f"ERROR: {FULL}"


def test_healthz_is_503_with_the_reason_a_real_heartbeat_gives(mesh):
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    monitor = mesh.start("monitor", "monitor", "--http", f"127.0.0.1:{port}", "--no-dashboard")
    mesh.wait_ready("monitor", "*", proc=monitor)
    publisher = mesh.session.declare_publisher(
        f"{mesh.prefix}/svc/tracker/t0/status", encoding=zenoh.Encoding(m.Status.wire_encoding())
    )

    def unhealthy_with_the_reason():
        publisher.put(m.encode(samples.status("tracker", "t0", "error", time.time_ns(), info={"error": FULL})))
        code, body = get(url + "healthz")
        return code == 503 and json.loads(body)["reasons"] == [f"tracker t0 is in error: {FULL}"]

    try:
        wait_for(unhealthy_with_the_reason, 30, step=0.3, what="503 with the state folder's reason", procs=[monitor])
    finally:
        publisher.undeclare()
