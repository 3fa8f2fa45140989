"""Real processes (#30): the live page in a headless Chromium draws the settings' zones and lines
over the camera's view with their counts and links an event's clip from the event grid; a finite
run's summary has each zone and line."""

from __future__ import annotations

import json
import re

from services.recorder.clip_index import track_clip
from shared import messages as m
from shared.procs import wait_for
from tests import samples
from tests.harness import free_port
from tests.integration.test_monitor_http import get
from tests.integration.test_monitor_page import browse
from tests.monitor.test_zones import SETTINGS


def test_the_page_draws_zones_and_lines_with_counts_and_links_clips(mesh, tmp_path):
    settings = tmp_path / "zones.toml"
    settings.write_text(SETTINGS)
    clips = tmp_path / "clips"
    clips.mkdir()
    (clips / track_clip("cam0", "t#1", 3)).write_bytes(b"a clip")
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    monitor = mesh.start("monitor", "monitor", "--settings", str(settings), "--http", f"127.0.0.1:{port}",
                         "--no-dashboard", "--clips", str(clips))  # fmt: skip
    camera = mesh.start("camera", "camera", "--source", "synthetic:640x480", "--fps", "10")
    mesh.wait_ready("monitor", "*", proc=monitor)
    status = samples.status("tracker", "tracker-0", counters={"zone.bay.entered.person": 4, "line.door.in.person": 2,
                            "line.door.out.person": 1}, gauges={"zone.bay.occupancy.person": 2})  # fmt: skip
    new = samples.event("new", 3, tracker="t#1", event_id=0)

    def counted_and_drawn() -> bool:
        mesh.session.put("vm/svc/tracker/tracker-0/status", m.encode(status), encoding=m.Status.wire_encoding())
        mesh.session.put("vm/cam0/events", m.encode(new), encoding=m.TrackEvent.wire_encoding())
        zones = json.loads(get(url + "api/zones")[1])["zones"]
        return bool(zones and zones[0]["entered"]) and get(url + "api/frame/cam0.jpg")[0] == 200

    wait_for(counted_and_drawn, 60, step=0.5, what="counts and a frame", procs=[monitor, camera])
    dom = browse(url, tmp_path / "profile", "--virtual-time-budget=5000", "--dump-dom")
    assert re.search(r'<svg class="zones" id="zones-cam0"[^>]*viewBox="0 0 640 480"', dom), dom[:3000]
    assert '<g class="zone" data-zone="bay"><polygon points="10,10 200,10 200,150 10,150">' in dom
    assert "bay: now person 2; entered person 4" in dom
    assert '<g class="line" data-line="door"><line x1="0" y1="300" x2="640" y2="300">' in dom
    assert "door: in person 2; out person 1" in dom
    assert f'<a href="/clips/{track_clip("cam0", "t#1", 3)}" class="clip"' in dom
    assert '<section id="zones-section">' in dom  # the table of every zone and line, shown
    assert "<tr><td>zone bay</td><td>cam0</td><td>person 2</td><td>person 4</td>" in dom
    assert "<tr><td>line door</td><td>cam0</td><td></td><td></td><td>person 2</td><td>person 1</td></tr>" in dom


def test_the_end_of_run_summary_has_each_zone_and_line(mesh, tmp_path):
    """Real processes: a finite camera run; the summary JSON and the printed lines have the counts."""
    settings = tmp_path / "zones.toml"
    settings.write_text(SETTINGS)
    summary = tmp_path / "summary.json"
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    monitor = mesh.start("monitor", "monitor", "--settings", str(settings), "--http", f"127.0.0.1:{port}",
                         "--no-dashboard", "--summary-json", str(summary), "--exit-at-end",
                         "--end-timeout-s", "2")  # fmt: skip
    mesh.wait_ready("monitor", "*", proc=monitor)
    status = samples.status("tracker", "tracker-0", counters={"zone.bay.entered.person": 3, "line.door.in.person": 1},
                            gauges={})  # fmt: skip

    def counted() -> bool:
        mesh.session.put("vm/svc/tracker/tracker-0/status", m.encode(status), encoding=m.Status.wire_encoding())
        return json.loads(get(url + "api/zones")[1])["zones"][0]["entered"] == {"person": 3}

    wait_for(counted, 30, step=0.3, what="the tracker's counts", procs=[monitor])
    mesh.start("camera", "camera", "--source", "synthetic:160x120", "--fps", "20", "--max-frames", "20", "--no-loop")
    assert monitor.wait(60) == 0, monitor.log()[-3000:]
    written = json.loads(summary.read_text())["zones"]
    assert written["zones"]["bay"]["entered"] == {"person": 3} and written["zones"]["bay"]["occupancy"] == {"person": 0}
    assert written["lines"]["door"]["in"] == {"person": 1} and written["lines"]["door"]["out"] == {}
    log = monitor.log()
    assert "summary zone bay (cam0): entered person=3; occupancy at the end person=0" in log
    assert "summary line door (cam0): crossed in person=1; out 0" in log
