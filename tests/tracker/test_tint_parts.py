"""The tracker's parts wired as the service wires them, in process, without Zenoh (#27, #30):

- every camera's frames are tracked in media-time order, whatever order they arrive in, and a
  camera's tracks end, and its frames count as done (Acks, checkpoints), only once tracked;
- zones and lines: each frame's tracks through the zone engine, its events collected, each
  object event given its zones, the counts in Status, and a run checkpointed midway and
  restored carries on with the same zone events and counts.

Expected values come from the scene's geometry: a person's feet (the box's bottom centre) move
3 px per frame to the right, from x = 35.
"""

from __future__ import annotations

import logging
from collections import defaultdict

import msgspec
import pytest

from services.tracker.byte_tracker import TrackerConfig
from services.tracker.camera_state import TrackerState
from services.tracker.cameras import CameraPolicy, Cameras, fill_stats
from services.tracker.checkpoint import AckSender, Checkpointer
from services.tracker.durability import CheckpointFile, EventJournal
from services.tracker.history import EventHistory
from services.tracker.publish import PublishConfig, TrackPublisher
from services.tracker.reorder import Reorderer
from services.tracker.spatial import Spatial
from services.tracker.zone_events import TrackerZones, zone_settings
from services.zones.spec import LineSpec, ZoneSpec
from shared import messages as m
from shared.service import RateLimitedLog
from shared.settings import UsageError
from tests import samples

LOG = logging.getLogger("test.tracker.tint")
FRAME_NS = 40_000_000
START_NS = 1_000_000_000
LINE_X = 200.0
ZONE_X = (250.0, 400.0)
DOOR = LineSpec(name="door", camera="cam0", start=[LINE_X, 0.0], end=[LINE_X, 480.0])
BAY = ZoneSpec(
    name="bay", camera="cam0", polygon=[[ZONE_X[0], 0.0], [ZONE_X[1], 0.0], [ZONE_X[1], 300.0], [ZONE_X[0], 300.0]]
)


class Outputs:
    def __init__(self):
        self.sent_tracks: list[m.Tracks] = []
        self.events: list[m.TrackEvent] = []
        self.zones: list[m.ZoneEvent] = []

    def tracks(self, msg: m.Tracks) -> None:
        self.sent_tracks.append(msg)

    def event(self, msg: m.TrackEvent) -> None:
        self.events.append(msg)

    def zone(self, msg: m.ZoneEvent) -> None:
        self.zones.append(msg)


class Parts:
    """The service's parts around ``folder`` (None: no state folder), with ``zones`` and ``lines``."""

    def __init__(self, folder=None, zones=(), lines=(), policy: CameraPolicy | None = None):
        self.counters: defaultdict[str, int] = defaultdict(int)
        self.gauges: dict[str, float] = {}
        self.info: dict[str, str] = {}
        self.outputs = Outputs()
        settings = zone_settings(list(zones), list(lines), [])
        tracker_zones = TrackerZones(settings, self.outputs, self.counters) if zones or lines else None
        self.state = TrackerState(run_id="trk#abc123", spatial=Spatial(), zones=tracker_zones)
        self.history = EventHistory(1000)
        self.checkpointer = Checkpointer(
            CheckpointFile(folder / "t.state") if folder else None,
            EventJournal(folder / "t.events") if folder else None,
            self.reorderer,
            LOG,
            self.counters,
            self.info,
            interval_s=0.0,
            applied_below=lambda cid, cam: self.cameras.applied_below(cid, cam),
        )
        self.checkpointer.restore(self.state, self.history)
        self.publisher = TrackPublisher(
            PublishConfig(thumbnails=False),
            self.state,
            self.outputs,
            self.checkpointer.journal,
            self.history,
            None,
            self.counters,
            lambda: None,
        )
        self.cameras = Cameras(
            policy or CameraPolicy(lossless=True, fusion_wait_s=10.0, update_interval_s=0.5),
            self.state,
            self.publisher,
            TrackerConfig(min_hits=2),
            self.reorderer,
            self.counters,
            RateLimitedLog(LOG),
        )
        self.acks: list[tuple[str, m.Ack]] = []
        self.ack_sender = AckSender(
            self.state,
            "p1",
            folder is not None,
            lambda cid, ack: self.acks.append((cid, ack)),
            applied_below=lambda cid, cam: self.cameras.applied_below(cid, cam),
        )

    @staticmethod
    def reorderer() -> Reorderer:
        return Reorderer(30.0, 256, wait_for_gaps=True)

    def status(self) -> tuple[dict[str, int], dict[str, float]]:
        fill_stats(self.state, self.counters, self.gauges, self.info)
        return dict(self.counters), dict(self.gauges)


def walk(n: int, camera_id: str = "cam0", stamp0: int = START_NS) -> list[m.Detections]:
    """One person walking right (feet at x = 35 + 3 seq, y = 220), another standing at x = 430."""
    return [
        samples.detections(
            [samples.person((10 + 3 * seq, 100, 60 + 3 * seq, 220), 0.85), samples.person((400, 60, 460, 180), 0.9)],
            camera_id=camera_id,
            seq=seq,
            stamp_ns=stamp0 + seq * FRAME_NS,
            stream="run1",
        )
        for seq in range(n)
    ]


def run(parts: Parts, frames, t0: float = 0.0) -> None:
    for i, msg in enumerate(frames):
        parts.cameras.on_detections(msg, t0 + i * 0.01)
        parts.cameras.tick(t0 + i * 0.01)


def zone_content(events: list[m.ZoneEvent]) -> list[tuple]:
    return [(e.kind, e.zone, e.direction, e.track_id, e.label, e.seq, e.stamp_ns) for e in events]


# -- media-time order (#27) ----------------------------------------------------------------------
def test_two_cameras_are_tracked_in_media_time_order_whatever_they_arrive_in():
    parts = Parts()
    a, b = walk(20, "camA"), walk(20, "camB", START_NS + FRAME_NS // 2)  # camB half a frame after camA
    parts.cameras.on_camera_running("camA")
    parts.cameras.on_camera_running("camB")
    run(parts, a[:12])  # camA runs ahead: nothing of it is tracked before camB's frames of that time
    assert parts.outputs.sent_tracks == []
    acked = parts.ack_sender.ack("camA", parts.state.cameras["camA"])
    assert (acked.applied_below, acked.held) == (0, list(range(12)))  # released, not tracked: not done
    run(parts, b + a[12:])
    order = [(t.stamp_ns, t.camera_id) for t in parts.outputs.sent_tracks]
    assert order == sorted(order) and len(order) == 39  # camB's last waits for camA's next
    parts.cameras.flush_all()
    assert len(parts.outputs.sent_tracks) == 40


def test_a_camera_ends_its_tracks_only_once_its_last_frame_is_tracked():
    parts = Parts()
    a, b = walk(10, "camA"), walk(10, "camB", START_NS + FRAME_NS // 2)
    for cam in ("camA", "camB"):
        parts.cameras.on_camera_running(cam)
    run(parts, a)
    status = m.Status(
        service="camera",
        instance="camA",
        host="h",
        pid=1,
        state="end_of_stream",
        started_ns=0,
        stamp_ns=0,
        info={"last_seq": "9", "stream": "run1"},
    )
    assert parts.cameras.on_end_of_stream(status, 1.0) is None
    parts.cameras.tick(1.0)
    assert not parts.state.cameras["camA"].flushed  # its frames still wait for camB's
    assert not any(e.kind == "end" for e in parts.outputs.events)
    run(parts, b, 1.0)
    parts.cameras.tick(2.0)
    assert parts.state.cameras["camA"].flushed
    assert [t.seq for t in parts.outputs.sent_tracks if t.camera_id == "camA"] == list(range(10))
    ends = [e for e in parts.outputs.events if e.kind == "end" and e.camera_id == "camA"]
    assert ends and all(e.seq <= 9 for e in ends)


def test_declared_cameras_hold_the_start_until_each_has_sent():
    policy = CameraPolicy(
        lossless=True, fusion_wait_s=10.0, start_wait_s=10.0, fusion_cameras=frozenset({"camA", "camB"})
    )
    parts = Parts(policy=policy)
    a, b = walk(20, "camA"), walk(20, "camB", START_NS + FRAME_NS // 2)
    parts.cameras.on_camera_running("camA")  # camB's Status has not come yet: it starts later
    run(parts, a)
    assert parts.outputs.sent_tracks == []
    run(parts, b, 1.0)
    parts.cameras.flush_all()
    order = [(t.stamp_ns, t.camera_id) for t in parts.outputs.sent_tracks]
    assert order == sorted(order) and len(order) == 40
    assert parts.cameras.order.stats.late == 0


def test_one_camera_is_tracked_at_once():
    parts = Parts(policy=CameraPolicy(lossless=True, fusion_wait_s=10.0, start_wait_s=10.0))
    parts.cameras.on_camera_running("cam0")
    run(parts, walk(5))
    assert [t.seq for t in parts.outputs.sent_tracks] == list(range(5))


# -- zones (#30) ---------------------------------------------------------------------------------
def first_seq_past(x: float) -> int:
    """The first seq whose feet (x = 35 + 3 seq) are past ``x``."""
    return next(s for s in range(1000) if 35 + 3 * s > x)


def test_zone_and_line_events_counts_and_event_zones():
    parts = Parts(zones=[BAY], lines=[DOOR])
    run(parts, walk(100))
    counters, gauges = parts.status()
    crosses = [e for e in parts.outputs.zones if e.kind == "cross"]
    assert len(crosses) == 1 and crosses[0].label == "person"
    hysteresis = DOOR.hysteresis
    assert first_seq_past(LINE_X) <= crosses[0].seq <= first_seq_past(LINE_X + hysteresis)
    enters = [e for e in parts.outputs.zones if e.kind == "enter"]
    inertia_frames = round(BAY.inertia_s * 1e9 / FRAME_NS)
    inside_from = first_seq_past(ZONE_X[0])
    assert len(enters) == 1 and inside_from + inertia_frames - 1 <= enters[0].seq <= inside_from + inertia_frames + 1
    walker = enters[0].track_id
    assert crosses[0].track_id == walker
    direction = crosses[0].direction
    assert counters[f"line.door.{direction}.person"] == 1
    assert counters["zone.bay.entered.person"] == 1 and gauges["zone.bay.occupancy.person"] == 1.0
    later = [e for e in parts.outputs.events if e.track_id == walker and e.seq > enters[0].seq]
    assert later and all(e.current_zones == ["bay"] == e.entered_zones for e in later)
    earlier = [e for e in parts.outputs.events if e.track_id == walker and e.seq < inside_from]
    assert earlier and all(e.current_zones == [] == e.entered_zones for e in earlier)

    parts.cameras.flush_all()  # end of the run: the walker exits, its end event names the zone
    exits = [e for e in parts.outputs.zones if e.kind == "exit"]
    assert [(e.track_id, e.zone) for e in exits] == [(walker, "bay")] and exits[0].dwell_s > 0
    end = next(e for e in parts.outputs.events if e.kind == "end" and e.track_id == walker)
    assert (end.current_zones, end.entered_zones) == ([], ["bay"])
    _, gauges = parts.status()
    assert gauges["zone.bay.occupancy.person"] == 0.0
    assert all(e.tracker == "trk#abc123" and e.camera_id == "cam0" for e in parts.outputs.zones)


def test_the_line_direction_follows_the_segment():
    reverse = LineSpec(name="door", camera="cam0", start=DOOR.end, end=DOOR.start)
    one, two = Parts(lines=[DOOR]), Parts(lines=[reverse])
    run(one, walk(60))
    run(two, walk(60))
    (a,), (b,) = one.outputs.zones, two.outputs.zones
    assert {a.direction, b.direction} == {"in", "out"}


def test_a_run_restored_from_its_checkpoint_carries_on_with_the_same_zone_events_and_counts(tmp_path):
    frames = walk(100)
    whole = Parts(zones=[BAY], lines=[DOOR])
    run(whole, frames)
    whole.cameras.flush_all()

    first = Parts(tmp_path, zones=[BAY], lines=[DOOR])
    run(first, frames[:75])  # past the line, inside the bay, not yet entered
    first.checkpointer.save(first.state, first.history, 1.0)
    run(first, frames[75:80])  # after the checkpoint, then killed: done again below
    second = Parts(tmp_path, zones=[BAY], lines=[DOOR])
    run(second, frames[75:])
    second.cameras.flush_all()

    before = [e for e in first.outputs.zones if e.seq < 75]
    assert zone_content(before + second.outputs.zones) == zone_content(whole.outputs.zones)
    assert {k: v for k, v in second.status()[0].items() if k.startswith(("zone.", "line."))} == {
        k: v for k, v in whole.status()[0].items() if k.startswith(("zone.", "line."))
    }
    replayed = {e.event_id: e for e in first.outputs.events + second.outputs.events}
    strip = [msgspec.structs.replace(e, publish_ns=0) for e in replayed.values()]
    assert strip == [msgspec.structs.replace(e, publish_ns=0) for e in whole.outputs.events]


@pytest.mark.parametrize(
    ("zones", "lines", "problem"),
    [
        ([BAY, BAY], [], "used twice"),
        ([ZoneSpec(name="x", polygon=[[0, 0], [1, 0], [1, 1]])], [], "names its camera"),
        ([], [LineSpec(name="l", camera="c", start=[1, 1], end=[1, 1])], "same point"),
    ],
)
def test_bad_zone_settings_are_one_line_usage_errors(zones, lines, problem):
    with pytest.raises(UsageError) as err:
        zone_settings(zones, lines, [])
    assert problem in str(err.value) and "\n" not in str(err.value)
