"""The monitor's zone and line counts (#30): from the tracker's Status and the ZoneEvents, in
the stats, /api/zones, /metrics, the table, the events log and the end-of-run summary."""

from __future__ import annotations

import json

import pytest
from prometheus_client.parser import text_string_to_metric_families

from services.monitor.limits import LabelCap
from services.monitor.metrics import Metrics
from services.monitor.run_summary import build_summary, summary_lines
from services.monitor.settings import MonitorSettings, check_zones
from services.monitor.table import stats_table
from services.monitor.zone_counts import ZoneCounts, parse_key
from services.zones.spec import LineSpec, ZoneSpec
from shared import messages as m
from shared.procs import wait_for
from shared.settings import UsageError
from tests import samples
from tests.harness import free_port
from tests.integration.test_monitor_http import get

BAY = ZoneSpec(name="bay", camera="cam0", polygon=[[10, 10], [200, 10], [200, 150], [10, 150]])
DOOR = LineSpec(name="door.1", camera="cam0", start=[0, 300], end=[640, 300])


def zone_event(kind: m.ZoneEventKind, zone: str, track_id: int, seq: int, label: str = "person", **fields):
    return m.ZoneEvent(camera_id="cam0", tracker="t#1", kind=kind, zone=zone, track_id=track_id, label=label,
                       seq=seq, stamp_ns=seq * 1000, **fields)  # fmt: skip


def tracker_status(counters: dict, gauges: dict, instance: str = "tracker-0") -> m.Status:
    return samples.status("tracker", instance, counters=counters, gauges=gauges)


def test_status_keys_parse_with_dots_in_names():
    assert parse_key("zone.bay.entered.person") == ("entered", "bay", "person")
    assert parse_key("zone.a.b.occupancy.car") == ("occupancy", "a.b", "car")
    assert parse_key("line.door.1.in.person") == ("in", "door.1", "person")
    assert parse_key("line.door.out.traffic light") == ("out", "door", "traffic light")
    assert parse_key("frames_tracked") is None and parse_key("zone.bay") is None


def test_counts_are_the_more_of_status_and_events_and_occupancy_follows_the_events():
    counters: dict[str, int] = {}
    logged: list[m.ZoneEvent] = []
    zones = ZoneCounts([BAY], [DOOR], LabelCap(10), counters, on_zone_event=logged.append)
    # A monitor started late: the tracker's Status says 5 entered, 2 inside, 3 in / 1 out.
    zones.on_status(
        tracker_status(
            {"zone.bay.entered.person": 5, "line.door.1.in.person": 3, "line.door.1.out.person": 1},
            {"zone.bay.occupancy.person": 2.0},
        )
    )
    snap = zones.snapshot()
    assert snap["zones"]["bay"]["entered"] == {"person": 5} and snap["zones"]["bay"]["occupancy"] == {"person": 2}
    assert snap["lines"]["door.1"]["in"] == {"person": 3} and snap["lines"]["door.1"]["out"] == {"person": 1}
    # Live events after it: one more enters, one leaves, one crosses in; a duplicate is dropped.
    for ev in (zone_event("enter", "bay", 7, 10), zone_event("exit", "bay", 3, 11), zone_event("exit", "bay", 4, 12)):
        assert zones.on_event(ev)
    assert zones.on_event(zone_event("cross", "door.1", 7, 13, direction="in"))
    assert not zones.on_event(zone_event("cross", "door.1", 7, 13, direction="in"))
    assert counters["zone_events_duplicate"] == 1 and len(logged) == 4
    snap = zones.snapshot()
    assert snap["zones"]["bay"]["occupancy"] == {"person": 1}  # 2 + 1 - 2
    assert snap["zones"]["bay"]["entered"] == {"person": 5}  # the tracker's 5 include more than the 1 seen
    assert snap["lines"]["door.1"]["in"] == {"person": 3}
    # The tracker's next Status includes them: the events since are not counted twice.
    zones.on_status(
        tracker_status(
            {"zone.bay.entered.person": 6, "line.door.1.in.person": 4, "line.door.1.out.person": 1},
            {"zone.bay.occupancy.person": 1.0},
        )
    )
    snap = zones.snapshot()
    assert snap["zones"]["bay"] == {"occupancy": {"person": 1}, "entered": {"person": 6}, "camera": "cam0",
                                    "frame": "image"}  # fmt: skip
    assert snap["lines"]["door.1"]["in"] == {"person": 4}
    # Everyone leaves: the engine's Status has no gauge for an empty zone, only its entries.
    zones.on_event(zone_event("exit", "bay", 7, 14))
    zones.on_status(tracker_status({"zone.bay.entered.person": 6}, {}))
    assert zones.snapshot()["zones"]["bay"]["occupancy"] == {"person": 0}
    zones.on_event(zone_event("enter", "bay", 8, 15))  # and one comes back in
    assert zones.snapshot()["zones"]["bay"]["occupancy"] == {"person": 1}


def test_a_monitor_with_no_status_counts_the_events_alone_and_bounds_unknown_shapes():
    counters: dict[str, int] = {}
    zones = ZoneCounts([BAY], [], LabelCap(10), counters, max_shapes=2)
    zones.on_event(zone_event("enter", "bay", 1, 1))
    zones.on_event(zone_event("enter", "bay", 2, 2, label="dog"))
    zones.on_event(zone_event("exit", "bay", 1, 3))
    zones.on_event(zone_event("exit", "bay", 1, 4))  # an exit more than enters: never below 0
    zones.on_event(zone_event("cross", "gate", 1, 5, direction="out"))  # not declared: learned
    assert not zones.on_event(zone_event("enter", "elsewhere", 1, 6))  # past max_shapes
    snap = zones.snapshot()
    assert snap["zones"]["bay"]["entered"] == {"dog": 1, "person": 1}
    assert snap["zones"]["bay"]["occupancy"] == {"dog": 1, "person": 0}
    assert snap["lines"]["gate"] == {"in": {}, "out": {"person": 1}, "camera": "cam0", "frame": ""}
    assert counters["zones_refused"] == 1 and "elsewhere" not in snap["zones"]


def test_metrics_table_and_summary_have_the_counts():
    zones = ZoneCounts([BAY], [DOOR], LabelCap(10), {})
    zones.on_event(zone_event("enter", "bay", 1, 1))
    zones.on_event(zone_event("cross", "door.1", 1, 2, direction="out"))
    metrics = Metrics()
    metrics.watch_zones(zones.snapshot)
    families = {f.name: f for f in text_string_to_metric_families(metrics.exposition().decode())}
    (occupancy,) = families["visionmesh_zone_occupancy"].samples
    assert occupancy.labels == {"camera": "cam0", "zone": "bay", "label": "person"} and occupancy.value == 1
    (entered,) = families["visionmesh_zone_entered"].samples
    assert entered.name == "visionmesh_zone_entered_total" and entered.value == 1
    (crossed,) = families["visionmesh_line_crossed"].samples
    assert crossed.labels == {"camera": "cam0", "line": "door.1", "direction": "out", "label": "person"}
    stats = {"cameras": {}, "services": [], **zones.snapshot()}
    table = stats_table(stats)
    assert "zone bay" in table and "entered person=1" in table and "line door.1" in table and "out person=1" in table
    summary = build_summary(stats, {"new": 0, "end": 0, "without_end": 0}, [])
    assert summary["zones"]["zones"]["bay"]["entered"] == {"person": 1}
    lines = summary_lines(summary)
    assert "summary zone bay (cam0): entered person=1; occupancy at the end person=1" in lines
    assert "summary line door.1 (cam0): crossed in 0; out person=1" in lines


def test_bad_zones_are_a_usage_error():
    with pytest.raises(UsageError, match="names its camera"):
        check_zones(MonitorSettings(zones=[ZoneSpec(name="a", polygon=[[0, 0], [1, 0], [1, 1]])]))
    with pytest.raises(UsageError, match="used twice"):
        check_zones(MonitorSettings(zones=[BAY], lines=[LineSpec(name="bay", camera="c", start=[0, 0], end=[1, 1])]))


SETTINGS = """
[[monitor.zones]]
name = "bay"
camera = "cam0"
polygon = [[10, 10], [200, 10], [200, 150], [10, 150]]

[[monitor.lines]]
name = "door"
camera = "cam0"
start = [0, 300]
end = [640, 300]
"""


def test_a_running_monitor_shows_the_counts_everywhere(mesh, tmp_path):
    """A real monitor; the test publishes the tracker's Status and ZoneEvents itself."""
    settings = tmp_path / "zones.toml"
    settings.write_text(SETTINGS)
    log = tmp_path / "events.jsonl"
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    monitor = mesh.start("monitor", "monitor", "--settings", str(settings), "--http", f"127.0.0.1:{port}",
                         "--no-dashboard", "--events-log", str(log))  # fmt: skip
    mesh.wait_ready("monitor", "*", proc=monitor)
    geometry = json.loads(get(url + "api/zones")[1])
    assert [z["name"] for z in geometry["zones"]] == ["bay"] and geometry["zones"][0]["polygon"][2] == [200, 150]
    assert geometry["lines"][0]["start"] == [0, 300]
    status = tracker_status({"zone.bay.entered.person": 4, "line.door.in.person": 2}, {"zone.bay.occupancy.person": 1})
    events = [zone_event("enter", "bay", 9, 20), zone_event("cross", "door", 9, 21, direction="out")]

    def zones() -> list[dict]:
        return json.loads(get(url + "api/zones")[1])["zones"]

    def status_counted() -> bool:
        mesh.session.put("vm/svc/tracker/tracker-0/status", m.encode(status), encoding=m.Status.wire_encoding())
        return zones()[0]["entered"] == {"person": 4}

    wait_for(status_counted, 30, step=0.5, what="the tracker's counts", procs=[monitor])
    assert zones()[0]["occupancy"] == {"person": 1}

    def events_counted() -> bool:  # sent again until seen: the monitor counts each once
        for ev in events:
            mesh.session.put("vm/cam0/zones", m.encode(ev), encoding=m.ZoneEvent.wire_encoding())
        return zones()[0]["occupancy"] == {"person": 2}  # the gauge and the enter since

    wait_for(events_counted, 30, step=0.5, what="the zone events", procs=[monitor])
    assert zones()[0]["entered"] == {"person": 4}  # the tracker's 4 include more than the one seen
    stats = json.loads(get(url + "api/stats")[1])
    assert stats["lines"]["door"] == {"in": {"person": 2}, "out": {"person": 1}, "camera": "cam0", "frame": "image"}
    families = {f.name: f for f in text_string_to_metric_families(get(url + "metrics")[1].decode())}
    (crossed_in,) = [s for s in families["visionmesh_line_crossed"].samples if s.labels["direction"] == "in"]
    assert crossed_in.value == 2 and crossed_in.labels["line"] == "door"
    records = [json.loads(line) for line in log.read_text().splitlines()]
    zone_records = [r for r in records if r.get("record") == "zone"]
    assert [(r["kind"], r["zone"]) for r in zone_records] == [("enter", "bay"), ("cross", "door")]  # each once
    page = get(url)[1].decode()
    assert "/api/zones" in page and "renderZones" in page  # the page draws them over the view


def test_a_bad_zone_stops_the_monitor_with_one_line(mesh, tmp_path):
    settings = tmp_path / "bad.toml"
    settings.write_text(SETTINGS.replace('camera = "cam0"\npolygon', "polygon"))
    monitor = mesh.start("monitor", "monitor", "--settings", str(settings), "--http", "")
    assert monitor.wait(30) == 2
    assert "zone bay: an image zone names its camera" in monitor.log() and "Traceback" not in monitor.log()
