"""A service still starting (#31): ``state == "starting"`` with ``info["starting"]`` shows as
starting in /healthz (not healthy yet), the stats, the table and the page, never as down."""

from __future__ import annotations

import json
import shutil
import subprocess
import time

import pytest
import zenoh

from services.monitor.health import problems
from services.monitor.stats import Services
from services.monitor.table import service_state, stats_table
from shared import messages as m
from shared.procs import wait_for
from tests import samples
from tests.harness import REPO, free_port
from tests.integration.test_monitor_http import get

S = 1_000_000_000
WARMING = {"starting": "warming the tracker"}


def test_a_starting_service_is_not_healthy_yet_and_not_down():
    book = Services()
    book.on_status(samples.status("tracker", "t0", "starting", 10 * S, info=WARMING))  # no token yet
    assert problems(book.by_key.values(), 11 * S) == ["tracker t0 is starting: warming the tracker"]
    (snap,) = book.snapshot()
    assert (snap["state"], snap["starting"], snap["up"]) == ("starting", "warming the tracker", False)
    assert service_state(snap) == "starting: warming the tracker"
    assert "starting: warming the tracker" in stats_table({"services": [snap]}) and "DOWN" not in stats_table(
        {"services": [snap]}
    )
    book.on_token("tracker", "t0", True, 12 * S)
    book.on_status(samples.status("tracker", "t0", "ready", 12 * S))
    assert problems(book.by_key.values(), 12 * S) == []


def test_a_start_whose_heartbeat_stopped_is_down():
    book = Services()
    book.on_status(samples.status("detector", "d0", "starting", 10 * S, info={"starting": "loading the model"}))
    assert problems(book.by_key.values(), 30 * S) == ["detector is down (d0 left 20 s ago)"]


def test_the_page_shows_starting_not_down():
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed: the page's script is not run")
    page = (REPO / "services" / "monitor" / "page.html").read_text()
    start = page.index("function serviceState(s)")
    source = page[start : page.index("\n}\n", start) + 3]
    script = (
        "function el(tag, attrs, text) { return {tag, cls: attrs.class, text}; }\n"
        + source
        + "console.log(JSON.stringify([serviceState({state: 'starting', starting: 'loading the model', up: false}),"
        " serviceState({state: 'ready', up: true}), serviceState({state: 'stopping', up: false})]));"
    )
    shown = json.loads(subprocess.run([node, "-e", script], capture_output=True, text=True, check=True).stdout)
    assert [(c["cls"], c["text"]) for c in shown] == [
        ("starting", "starting: loading the model"),
        ("up", "ready"),
        ("down", "down"),
    ]


def test_healthz_and_stats_say_starting_for_a_real_heartbeat(mesh):
    """A real monitor process, and a Status heartbeat that says starting (as a tracker sends
    while it warms up), on the real status key."""
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    monitor = mesh.start("monitor", "monitor", "--http", f"127.0.0.1:{port}", "--no-dashboard")
    mesh.wait_ready("monitor", "*", proc=monitor)
    key = f"{mesh.prefix}/svc/tracker/t0/status"
    publisher = mesh.session.declare_publisher(key, encoding=zenoh.Encoding(m.Status.wire_encoding()))

    def starting_everywhere():
        publisher.put(m.encode(samples.status("tracker", "t0", "starting", time.time_ns(), info=WARMING)))
        code, body = get(url + "healthz")
        stats = json.loads(get(url + "api/stats")[1])
        tracker = [s for s in stats.get("services", []) if s["instance"] == "t0"]
        return (
            code == 503 and json.loads(body)["reasons"] == ["tracker t0 is starting: warming the tracker"] and tracker
        )

    try:
        (tracker,) = wait_for(starting_everywhere, 30, step=0.3, what="the monitor saying starting", procs=[monitor])
    finally:
        publisher.undeclare()
    assert tracker["state"] == "starting" and tracker["starting"] == "warming the tracker"
