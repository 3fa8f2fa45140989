"""One object across cameras is one object everywhere: one new and one end per object id, however
many handovers and merges, and a lossless verdict that counts per fused object (#27)."""

from __future__ import annotations

import json
from collections import Counter
from types import SimpleNamespace

import numpy as np

from services.monitor.run_summary import object_events, unique_total
from services.tracker.fusion import CameraFusion
from services.tracker.spatial import Spatial
from services.up.verdict import problems, verdict
from tests import samples

MS = 1_000_000


def _walk(f: CameraFusion, legs) -> list:
    """Feed ``legs``: (camera, track id, first step, last step), one person walking along x at
    1 m/s through the cameras' views, 10 steps a second; returns the fused events in order."""
    events = []
    for step in range(max(last for *_, last in legs) + 1):
        t = step * 100 * MS
        position = np.array([[1.0 + step * 0.1, 0.0, 0.85]])
        velocity = np.array([[1.0, 0.0, 0.0]])
        for cam, tid, first, last in legs:
            if first <= step <= last:
                f.observe(cam, t, [tid], [0], position, velocity)
                if step == first:
                    events.append(f.event(cam, tid, "new"))
        for cam, tid, _, last in legs:
            if step == last:
                events.append(f.event(cam, tid, "end"))
    return events


def test_a_handover_is_one_object_with_one_new_and_one_end():
    f = CameraFusion(tolerance_m=0.4)
    # camA sees steps 0-20, camB 15-40, camA again (a second track) 35-50: two handovers.
    events = _walk(f, [("camA", 1, 0, 20), ("camB", 7, 15, 40), ("camA", 2, 35, 50)])
    kinds = Counter(e.kind for e in events)
    assert (kinds["new"], kinds["end"]) == (1, 1)
    assert {e.object_id for e in events} == {0}
    assert f.unique_counts() == {("camA", 0): 1}
    assert events[-1].cameras == ("camA", "camB")


def test_announced_objects_that_merge_still_end_every_id_once():
    """camB's track had no depth until it was announced: two ids went out, then they merged.
    Each id gets its one end, and the person counts once."""
    f = CameraFusion(tolerance_m=0.4)
    here = np.array([[3.0, 0.0, 0.85]])
    f.observe("camA", 0, [1], [0], here)
    f.observe("camB", 0, [4], [0], None)
    first = [f.event("camA", 1, "new"), f.event("camB", 4, "new")]
    assert [(e.kind, e.object_id) for e in first] == [("new", 0), ("new", 1)]
    f.observe("camA", 100 * MS, [1], [0], here)
    assert f.observe("camB", 100 * MS, [4], [0], here + 0.05) == [0]
    ends = [f.event("camB", 4, "end"), f.event("camA", 1, "end")]
    assert sorted((e.kind, e.object_id) for e in ends) == [("end", 0), ("end", 1)]
    assert sum(f.unique_counts().values()) == 1


def test_only_the_announced_object_keeps_its_id_when_it_merges():
    f = CameraFusion(tolerance_m=0.4)
    here = np.array([[3.0, 0.0, 0.85]])
    f.observe("camA", 0, [1], [0], None)  # object 0, never announced
    f.observe("camB", 0, [4], [0], here)  # object 1
    assert f.event("camB", 4, "new").object_id == 1
    f.observe("camB", 100 * MS, [4], [0], here)
    assert f.observe("camA", 100 * MS, [1], [0], here) == [1]
    assert [f.event("camA", 1, "end").kind, f.event("camB", 4, "end").kind] == ["update", "end"]


def _summary(events: dict[str, dict], **extra) -> dict:
    cams = {
        cam: {"lost": {"frame": 0, "detections": 0, "tracks": 0}, "unique": unique, "events": ev}
        for cam, (ev, unique) in events.items()
    }
    return {"cameras": cams, **extra}


def test_the_verdict_counts_per_fused_object(tmp_path, capsys):
    handover = _summary(
        {"camA": ({"new": 1, "update": 2, "end": 0}, {"person": 1}), "camB": ({"new": 0, "end": 1}, {})}
    )
    assert problems(handover, ["camA", "camB"]) == []
    path = tmp_path / "summary.json"
    path.write_text(json.dumps(handover))
    lossless = SimpleNamespace(flow="lossless")
    assert verdict(lossless, str(path), ["camA", "camB"]) == 0
    open_one = _summary({"camA": ({"new": 2, "end": 0}, {}), "camB": ({"new": 0, "end": 1}, {})})
    path.write_text(json.dumps(open_one))
    assert verdict(lossless, str(path), ["camA", "camB"]) == 1
    assert "1 objects without an end event" in capsys.readouterr().err
    told = _summary({"camA": ({"new": 1, "end": 0}, {})}, objects={"new": 1, "end": 1, "without_end": 0})
    assert problems(told) == []  # the monitor's object count is the one that counts


def test_the_summary_counts_objects_over_every_camera():
    cams = [SimpleNamespace(events={"new": 2, "end": 1}), SimpleNamespace(events={"new": 1, "end": 2})]
    assert object_events(cams) == {"new": 3, "end": 3, "without_end": 0}
    assert unique_total([{"unique": {"person": 2}}, {"unique": {"person": 1, "car": 1}}]) == {"car": 1, "person": 3}


def test_what_an_event_says_does_not_depend_on_when_it_is_published():
    """Events wait for thumbnails, so camB's 'new' may go out before camA's although camA saw the
    person first; and an event published late must not name a camera that joined after it."""
    f = CameraFusion(tolerance_m=0.4)
    here = np.array([[3.0, 0.0, 0.85]])
    f.observe("camA", 0, [1], [0], here)
    f.observe("camB", 100 * MS, [7], [0], here)
    late_b = f.event("camB", 7, "new", 100 * MS)
    late_a = f.event("camA", 1, "new", 0)
    assert (late_b.kind, late_b.cameras) == ("update", ("camA", "camB"))
    assert (late_a.kind, late_a.object_id, late_a.cameras) == ("new", 0, ("camA",))
    assert f.event("camA", 1, "end", 200 * MS).cameras == ("camA", "camB")


def test_a_forgotten_camera_leaves_no_3d_state():
    spatial = Spatial()
    for n in range(50):  # cameras that come, are tracked, end and are forgotten
        cam = f"cam{n}"
        msg = samples.detections(
            [samples.person([10, 10, 50, 150], position_m=[3.0, 0.0, 0.9], position_frame="base_link")], cam, 0, 1
        )
        tracks = [samples.track(1, [10, 10, 50, 150])]
        spatial.on_tracks(msg, tracks)
        spatial.on_event(samples.event("new", 1, cam, 0, 1))
        spatial.on_event(samples.event("end", 1, cam, 0, 1))
        spatial.forget(cam)
    assert not spatial.motion and not spatial.frames and not spatial._classes and not spatial._last
    assert len(spatial.fusions["base_link"]) == 0
