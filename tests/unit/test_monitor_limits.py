"""The monitor's bounds (services/monitor/limits.py, and the caps in stats.py): what each keeps,
what it cuts, and that the cut is counted."""

from __future__ import annotations

import msgspec
import pytest

from services.monitor.limits import (
    OTHER,
    EventRing,
    LabelCap,
    Refused,
    Registry,
)
from services.monitor.stats import CameraStats, Services
from shared import messages as m
from tests import samples


def test_registry_refuses_beyond_the_cap_and_forgets_the_silent():
    table = Registry(cap=2, ttl_s=10.0, make=lambda key: [key])
    assert table.get("a", now=0.0) == ["a"]
    table.get("b", now=0.0)
    with pytest.raises(Refused):
        table.get("c", now=1.0)
    assert table.refused == 1
    table.get("a", now=8.0)  # heard again: stays
    assert table.expire(now=12.0) == ["b"] and table.expired == 1
    assert table.get("c", now=12.0) == ["c"] and len(table) == 2


def test_registry_keeps_what_the_caller_keeps():
    table = Registry(cap=2, ttl_s=1.0, make=lambda key: key)
    table.get("finished", now=0.0)
    assert table.expire(now=5.0, keep=lambda entry: entry == "finished") == []


def test_label_cap_maps_the_excess_to_other():
    cap = LabelCap(2)
    assert [cap(x) for x in ("person", "car", "person", "spam1", "spam2")] == ["person", "car", "person", OTHER, OTHER]
    assert cap.capped == 2


def _event(thumbnail: bytes, track_id: int = 1) -> m.TrackEvent:
    return samples.event("new", track_id, "c", best_score=0.5, thumbnail_jpeg=thumbnail)


def test_event_ring_bounds_count_and_thumbnail_bytes():
    ring = EventRing(max_count=100, max_bytes=1000, max_thumbnail_bytes=400)
    for i in range(10):
        ring.append(_event(b"x" * 300, i))
    assert ring.bytes <= 1000 and len(ring) == 3  # the oldest went to make room
    ring.append(_event(b"x" * 10_000_000, 99))
    assert ring.thumbnails_dropped == 1
    newest = list(ring)[-1]
    assert newest.track_id == 99 and newest.thumbnail_jpeg == b""


def test_services_cap_refuses_new_instances_and_reuses_silent_down_ones():
    s = Services(cap=2, ttl_s=1.0)
    s.on_token("detector", "a", True, 0)
    s.on_token("detector", "b", True, 0)
    s.on_token("detector", "spoof", True, 0)
    assert s.refused == 1 and ("detector", "spoof") not in s.by_key
    s.on_token("detector", "b", False, 0)
    s.on_token("detector", "new", True, int(2e9))  # b is down and silent: it makes room
    assert ("detector", "new") in s.by_key and ("detector", "b") not in s.by_key


def test_unique_ids_per_label_are_bounded_but_still_counted(monkeypatch):
    monkeypatch.setattr(CameraStats, "MAX_IDS_PER_LABEL", 3)
    cam = CameraStats("c")
    for i in range(10):
        cam.on_event(_event(b"", i), label="person")
    assert len(cam.unique["person"]) == 3 and cam.unique_counts() == {"person": 10}


def test_camera_stats_count_labels_through_the_shared_cap():
    cap = LabelCap(1)
    a, b = CameraStats("a", labels=cap), CameraStats("b", labels=cap)
    a.on_event(_event(b"", 1))
    spam = msgspec.structs.replace(_event(b"", 2), label="spam")
    b.on_event(spam)
    assert a.unique_counts() == {"person": 1} and b.unique_counts() == {OTHER: 1} and cap.capped == 1


def test_events_log_remembers_a_bounded_number_of_tracker_runs(tmp_path, monkeypatch):
    from services.monitor.events_log import EventsLog

    monkeypatch.setattr(EventsLog, "MAX_RUNS", 3)
    log = EventsLog(tmp_path / "events.jsonl")
    for run in range(10):
        assert log.write(msgspec.structs.replace(_event(b""), tracker=f"spam{run}#1"))
    assert log.write(msgspec.structs.replace(_event(b"", 5), tracker="spam9#1"))
    assert not log.write(msgspec.structs.replace(_event(b"", 5), tracker="spam9#1"))  # still known
    assert len(log.last_id) == 3
    log.close()
