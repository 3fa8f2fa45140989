"""Zone and line events on trajectories built here, with their geometry known exactly."""

from __future__ import annotations

import pytest

from services.zones.engine import Sighting, ZoneEngine
from services.zones.spec import parse_zone_settings
from shared.settings import UsageError

FPS = 10
STEP_NS = 1_000_000_000 // FPS
SQUARE = [[100, 100], [300, 100], [300, 300], [100, 300]]


def engine(zones=(), lines=(), ground=None) -> ZoneEngine:
    return ZoneEngine(parse_zone_settings({"zones": list(zones), "lines": list(lines)}), ground)


def foot_at(x: float, y: float, w: float = 20, h: float = 60) -> tuple[float, float, float, float]:
    """A box whose bottom-centre (the default anchor) is at (x, y)."""
    return (x - w / 2, y - h, x + w / 2, y)


def run(eng: ZoneEngine, frames, camera="cam0"):
    """Feed ``frames`` (a list of sightings per frame) at 10 fps; all events, in order."""
    events = []
    for i, sightings in enumerate(frames):
        events += eng.update(camera, i, i * STEP_NS, sightings)
    return events


def walk(xs, y=200.0, track=1, label="person", lost=()):
    return [[Sighting(track, label, foot_at(x, y), lost=i in lost)] for i, x in enumerate(xs)]


def kinds(events):
    return [(e.kind, e.name, e.direction) if e.kind == "cross" else (e.kind, e.name) for e in events]


def test_walking_through_a_zone_enters_after_the_inertia_and_exits_after_it():
    eng = engine([{"name": "bay", "camera": "cam0", "polygon": SQUARE, "inertia_s": 0.3}])
    xs = [60 + 25 * i for i in range(16)]  # 60 .. 435: inside from x = 110 (i = 2) to x = 285 (i = 9)
    events = run(eng, walk(xs))
    assert kinds(events) == [("enter", "bay"), ("exit", "bay")]
    enter, exit_ = events
    assert enter.seq == 2 + 3  # inside from frame 2; 0.3 s of media time later at 10 fps
    assert exit_.seq == 10 + 3  # outside from frame 10 (x = 310)
    assert exit_.dwell_s == pytest.approx(0.8)  # entered at frame 2 (the inertia counts), left at 10
    assert eng.entered[("bay", "person")] == 1 and not eng.occupancy()


def test_a_poke_shorter_than_the_inertia_never_enters():
    eng = engine([{"name": "bay", "camera": "cam0", "polygon": SQUARE, "inertia_s": 0.5}])
    xs = [80, 90, 110, 120, 110, 90, 80, 70]  # inside for 3 frames = 0.2 s < 0.5 s
    assert run(eng, walk(xs)) == []


def test_loitering_is_reported_once_per_stay():
    eng = engine([{"name": "bay", "camera": "cam0", "polygon": SQUARE, "inertia_s": 0, "loiter_s": 2}])
    events = run(eng, walk([200] * 60))
    assert kinds(events) == [("enter", "bay"), ("loiter", "bay")]
    assert events[1].seq == 20 and events[1].dwell_s == pytest.approx(2.0)


def test_a_track_lost_and_found_inside_a_zone_neither_exits_nor_enters_again():
    eng = engine([{"name": "bay", "camera": "cam0", "polygon": SQUARE, "inertia_s": 0.2}])
    # Inside, then 8 lost frames whose predicted boxes drift far outside, then found inside again.
    xs = [200] * 5 + [400 + 20 * i for i in range(8)] + [210] * 5
    lost = set(range(5, 13))
    frames = walk(xs, lost=lost) + [[]]  # then the track ends
    events = run(eng, frames)
    assert kinds(events) == [("enter", "bay"), ("exit", "bay")]
    assert events[1].seq == len(frames) - 1  # the exit is the end of the track, not the drift


def test_zones_count_only_their_labels():
    eng = engine([{"name": "walkway", "camera": "cam0", "polygon": SQUARE, "inertia_s": 0, "labels": ["person"]}])
    frames = [[Sighting(1, "person", foot_at(200, 200)), Sighting(2, "car", foot_at(210, 210))] for _ in range(3)]
    events = run(eng, frames)
    assert [(e.kind, e.label) for e in events] == [("enter", "person")]
    assert eng.occupancy() == {("walkway", "person"): 1}


def test_zones_of_a_track_are_its_current_and_entered_zones():
    zones = [
        {"name": "left", "camera": "cam0", "polygon": [[0, 0], [200, 0], [200, 400], [0, 400]], "inertia_s": 0},
        {"name": "right", "camera": "cam0", "polygon": [[200, 0], [400, 0], [400, 400], [200, 400]], "inertia_s": 0},
    ]
    eng = engine(zones)
    run(eng, walk([100, 150, 250, 300]))
    assert eng.zones_of("cam0", 1) == (["right"], ["left", "right"])


LINE = {"name": "door", "camera": "cam0", "start": [200, 100], "end": [200, 300], "hysteresis": 4}


def test_a_crossing_counts_once_per_track_and_direction():
    eng = engine(lines=[LINE])
    # start→end points down the screen, so its right-hand side is x < 200: walking right is 'out'.
    events = run(eng, walk(range(100, 320, 20)))
    assert kinds(events) == [("cross", "door", "out")]
    back = run(eng, walk(range(300, 90, -20), track=2))
    assert kinds(back) == [("cross", "door", "in")]
    assert eng.crossed == {("door", "out", "person"): 1, ("door", "in", "person"): 1}


def test_jitter_on_the_line_never_counts():
    eng = engine(lines=[LINE])
    xs = [180, 190] + [200 + (3 if i % 2 else -3) for i in range(40)]  # ±3 px inside the 4 px dead band
    assert run(eng, walk(xs)) == []


def test_jitter_across_the_line_counts_at_most_once_each_way():
    eng = engine(lines=[LINE])
    xs = [180] + [200 + (10 if i % 2 else -10) for i in range(40)]
    events = run(eng, walk(xs))
    assert sorted(e.direction for e in events) == ["in", "out"]


def test_crossing_the_lines_invisible_extension_does_not_count():
    eng = engine(lines=[LINE])  # the segment spans y = 100..300
    assert run(eng, walk(range(100, 320, 20), y=380)) == []  # crosses x = 200 at y = 380
    assert kinds(run(eng, walk(range(100, 320, 20), y=290, track=2))) == [("cross", "door", "out")]


def test_two_cameras_see_one_fused_person_as_one_object_in_a_ground_zone():
    """A safety circle of 1.5 m around base_link, two cameras on one base frame: the person walks
    in seen by camA, is handed over to camB while inside, and walks out seen by camB."""
    eng = engine([{"name": "safety", "frame": "base_link", "circle": [0, 0, 1.5], "inertia_s": 0}])
    path = [(-3 + 0.25 * i, 0.2) for i in range(25)]  # x from -3 to 3 m
    events = []
    for i, (x, y) in enumerate(path):
        stamp = i * STEP_NS
        a = [Sighting(1, "person", (0, 0, 1, 1), object_id=7, position=(x, y, 0.9), position_frame="base_link")]
        b = [Sighting(5, "person", (0, 0, 1, 1), object_id=7, position=(x + 0.05, y, 0.9), position_frame="base_link")]
        events += eng.update("camA", i, stamp, a if i < 14 else [])  # camA loses sight at x = 0.5 m
        events += eng.update("camB", i, stamp, b if i >= 8 else [])  # camB sees it from x = -1 m
        assert sum(eng.occupancy().values()) <= 1
    assert kinds(events) == [("enter", "safety"), ("exit", "safety")]
    assert {e.object_id for e in events} == {7}
    assert events[0].camera_id == "camA" and events[1].camera_id == "camB"
    assert eng.entered == {("safety", "person"): 1}


def test_a_ground_zone_for_a_plain_camera_through_its_homography():
    # 100 px per metre, the image origin at ground (-2, -1): a plane any camera above it could have.
    h = (0.01, 0, -2, 0, 0.01, -1, 0, 0, 1)
    eng = engine([{"name": "bay", "frame": "map", "polygon": [[0, 0], [1, 0], [1, 1], [0, 1]], "inertia_s": 0}],
                 ground={"cam0": ("map", h)})  # fmt: skip
    events = run(eng, walk([150, 250, 350], y=150))  # ground x = -0.5, 0.5, 1.5 at y = 0.5
    assert kinds(events) == [("enter", "bay"), ("exit", "bay")]
    assert events[1].speed_mps == pytest.approx(10.0)  # 1 m per 0.1 s


@pytest.mark.parametrize(
    "zone, problem",
    [
        ({"name": "z", "polygon": SQUARE}, "names its camera"),
        ({"name": "z", "camera": "cam0"}, "either polygon"),
        ({"name": "z", "frame": "base_link", "polygon": SQUARE, "circle": [0, 0, 1]}, "either polygon"),
        ({"name": "z", "camera": "cam0", "polygon": [[0, 0], [1, float("nan")], [2, 2]]}, "finite"),
        ({"name": "z", "frame": "base_link", "circle": [0, 0, -1]}, "radius > 0"),
    ],
)
def test_a_bad_zone_is_one_line_naming_it(zone, problem):
    with pytest.raises(UsageError, match=problem):
        parse_zone_settings({"zones": [zone]})


def test_a_name_used_twice_is_refused():
    with pytest.raises(UsageError, match="used twice"):
        parse_zone_settings(
            {"zones": [{"name": "a", "camera": "c", "polygon": SQUARE}], "lines": [LINE | {"name": "a"}]}
        )


def test_the_bench_row_counts_the_same_zones_it_times():
    """bench/zones.py's scene is real work: its tracks do enter zones and cross lines."""
    from bench import zones as bench

    eng = ZoneEngine(parse_zone_settings(bench._zone_tables()))
    events = [e for i, f in enumerate(bench._frames(300)) for e in eng.update("cam0", i, i * 33_333_333, f)]
    assert {e.kind for e in events} >= {"enter", "exit", "cross"}


def test_an_engine_restored_from_its_checkpoint_carries_on_as_if_never_stopped():
    """The tracker checkpoints the engine: a run cut in two, the second half on a restored engine
    built anew, gives the same events and counts as the run in one go."""
    import msgspec

    zones = [{"name": "bay", "camera": "cam0", "polygon": SQUARE, "inertia_s": 0.2, "loiter_s": 1}]
    frames = walk([50 + 20 * i for i in range(20)]) + walk([400 - 20 * i for i in range(20)], track=2) + [[]]
    whole = engine(zones, [LINE])
    expected = run(whole, frames)
    first, cut = engine(zones, [LINE]), 23
    events = [e for i, f in enumerate(frames[:cut]) for e in first.update("cam0", i, i * STEP_NS, f)]
    saved = msgspec.msgpack.decode(msgspec.msgpack.encode(first.to_state()))  # as a checkpoint file holds it
    second = engine(zones, [LINE])
    second.restore(saved)
    events += [e for i, f in enumerate(frames[cut:], cut) for e in second.update("cam0", i, i * STEP_NS, f)]
    assert events == expected and len(expected) >= 4
    assert second.status_counts() == whole.status_counts()
