"""The tracker's parts alone, in process, without Zenoh (#25): the checkpointer, the Acks, the
publisher, the cameras, the thumbnail fetcher and the event history, each built from what its
constructor is handed. The strongest check: a run checkpointed midway and restored into new
parts publishes, from there on, exactly what the uninterrupted run published.
"""

from __future__ import annotations

import logging
from collections import defaultdict

import msgspec

from services.tracker.byte_tracker import TrackerConfig
from services.tracker.camera_state import TrackerState
from services.tracker.cameras import CameraPolicy, Cameras, fill_stats
from services.tracker.checkpoint import AckSender, Checkpointer
from services.tracker.durability import CheckpointFile, EventJournal
from services.tracker.history import EventHistory
from services.tracker.publish import PublishConfig, TrackPublisher
from services.tracker.reorder import Reorderer
from services.tracker.spatial import Spatial
from services.tracker.thumbnails import ThumbnailFetcher
from shared import messages as m
from shared.keys import Keys
from shared.service import RateLimitedLog
from tests import samples

LOG = logging.getLogger("test.tracker.parts")


class Outputs:
    """What the publisher sent, in order (the service's are Zenoh publishers)."""

    def __init__(self):
        self.sent_tracks: list[m.Tracks] = []
        self.events: list[m.TrackEvent] = []

    def tracks(self, msg: m.Tracks) -> None:
        self.sent_tracks.append(msg)

    def event(self, msg: m.TrackEvent) -> None:
        self.events.append(msg)


class Parts:
    """The parts the service composes, wired the way it wires them, around ``folder``."""

    def __init__(self, folder=None, thumbnails=None, lossless=True):
        self.counters: defaultdict[str, int] = defaultdict(int)
        self.info: dict[str, str] = {}
        self.state = TrackerState(run_id="trk#abc123", spatial=Spatial())
        self.history = EventHistory(1000)
        self.outputs = Outputs()
        self.checkpointer = Checkpointer(
            CheckpointFile(folder / "t.state") if folder else None,
            EventJournal(folder / "t.events") if folder else None,
            self.reorderer,
            LOG,
            self.counters,
            self.info,
            interval_s=0.0,
        )
        self.checkpointer.restore(self.state, self.history)
        self.publisher = TrackPublisher(
            PublishConfig(thumbnails=thumbnails is not None),
            self.state,
            self.outputs,
            self.checkpointer.journal,
            self.history,
            thumbnails,
            self.counters,
            lambda: None,
        )
        self.cameras = Cameras(
            CameraPolicy(lossless=lossless),
            self.state,
            self.publisher,
            TrackerConfig(min_hits=2),
            self.reorderer,
            self.counters,
            RateLimitedLog(LOG),
            self.checkpointer.note_first_frame,
        )

    @staticmethod
    def reorderer() -> Reorderer:
        return Reorderer(30.0, 256, wait_for_gaps=True)


def scene(n: int = 60) -> list[m.Detections]:
    """Two people walking across, one leaving at frame 40: every event kind happens."""
    out = []
    for seq in range(n):
        objects = [samples.person((10 + 3 * seq, 100, 60 + 3 * seq, 220), 0.8 + 0.002 * seq)]
        if seq < 40:
            objects.append(samples.person((400, 50 + seq, 460, 170 + seq), 0.9))
        out.append(samples.detections(objects, seq=seq, stamp_ns=1_000_000_000 + seq * 40_000_000, stream="run1"))
    return out


def run(parts: Parts, frames, now: float = 0.0) -> None:
    for i, msg in enumerate(frames):
        parts.cameras.on_detections(msg, now + i * 0.04)
        parts.cameras.tick(now + i * 0.04)


def content(events):
    return [msgspec.structs.replace(e, publish_ns=0) for e in events]


def test_a_run_restored_from_its_checkpoint_continues_exactly(tmp_path):
    frames = scene()
    whole = Parts()
    run(whole, frames)
    whole.cameras.flush_all()

    first = Parts(tmp_path)
    run(first, frames[:25])
    first.checkpointer.save(first.state, first.history, 1.0)
    run(first, frames[25:30])  # published after the checkpoint, then killed: done again below
    second = Parts(tmp_path)
    assert second.state.cameras["cam0"].saved_below == 25
    assert not second.info.get("checkpoint"), second.info
    run(second, frames[25:])
    second.cameras.flush_all()

    assert [t.seq for t in second.outputs.sent_tracks] == list(range(25, 60))
    tracks = {t.seq: msgspec.structs.replace(t, publish_ns=0, tracking_ms=0.0) for t in second.outputs.sent_tracks}
    assert all(
        tracks[t.seq] == msgspec.structs.replace(t, publish_ns=0, tracking_ms=0.0)
        for t in whole.outputs.sent_tracks
        if t.seq >= 25
    )
    replayed = {e.event_id: e for e in first.outputs.events + second.outputs.events}
    assert content(replayed.values()) == content(whole.outputs.events)
    kinds = [e.kind for e in whole.outputs.events]
    assert kinds.count("new") == 2 and kinds.count("end") == 2
    # the history (the journal, then what was published again) holds every event
    assert {e.event_id for e in second.history.snapshot()} == set(replayed)


def test_acks_retire_what_was_checkpointed_only_when_durable(tmp_path):
    parts = Parts(tmp_path)
    run(parts, scene()[:10])
    sent: list[tuple[str, m.Ack]] = []
    durable = AckSender(parts.state, "p1", True, lambda cid, ack: sent.append((cid, ack)))
    durable.send_all()
    assert sent[-1][1].retired_below == 0 and sent[-1][1].applied_below == 10
    parts.checkpointer.save(parts.state, parts.history, 1.0)
    durable.send_all()
    assert sent[-1] == ("cam0", sent[-1][1]) and sent[-1][1].retired_below == 10
    AckSender(parts.state, "p1", False, lambda cid, ack: sent.append((cid, ack))).send_all()
    assert sent[-1][1].retired_below == 10 and sent[-1][1].tracker_run == "p1"


def test_a_fresh_start_after_a_bad_checkpoint_names_its_first_frame(tmp_path):
    (tmp_path / "t.state").write_bytes(b"\x00" * 100)
    parts = Parts(tmp_path)
    aside = next(p.name for p in tmp_path.iterdir() if ".bad-" in p.name)
    assert parts.info["checkpoint"] == f"corrupt: not a state file (moved to {aside}); counts restarted"
    run(parts, scene()[30:32])
    assert parts.info["checkpoint"].endswith("counts restarted at frame 30")
    assert parts.counters["rejected.state.checkpoint"] == 1


class FakeFetcher:
    def __init__(self):
        self.asked: list[tuple] = []

    def request(self, camera_id, stream, seq, track_id, score, box) -> None:
        self.asked.append((camera_id, track_id, seq))

    def gave_up(self, camera_id, track_id) -> bool:
        return False

    def why_missing(self, camera_id, track_id) -> str:
        return "still on its way"

    def forget(self, camera_id, track_id) -> None:
        pass


def test_a_new_event_waits_for_its_thumbnail():
    fetcher = FakeFetcher()
    parts = Parts(thumbnails=fetcher)
    run(parts, scene()[:3])
    assert fetcher.asked and not parts.outputs.events  # confirmed, held for the crop
    for camera_id, track_id, _ in fetcher.asked:
        parts.publisher.on_thumbnail(camera_id, track_id, 0.9, b"jpeg")
    parts.cameras.tick(0.2)
    assert parts.outputs.events and all(e.thumbnail_jpeg == b"jpeg" for e in parts.outputs.events)
    assert all(e.thumbnail_note == "" for e in parts.outputs.events)


def test_an_event_whose_crop_cannot_be_had_says_why_and_a_later_one_carries_it():
    """#29: the camera no longer holds the frames asked for (a loaded machine): after
    MAX_TRIES failed fetches the 'new' goes out with the reason; the track is asked again with
    its next frames, and its next event carries the crop."""
    delivered: list[tuple] = []
    answer = {"jpeg": None}

    def query(selector, on_reply, on_done):
        if answer["jpeg"] is not None:
            on_reply(answer["jpeg"])
        on_done()  # at once: no reply, so the frame was not held

    counters: defaultdict[str, int] = defaultdict(int)
    fetcher = ThumbnailFetcher(query, Keys("vm"), delivered.append, counters)
    parts = Parts(thumbnails=fetcher)
    frames = scene()

    def feed(msgs):
        for msg in msgs:
            parts.cameras.on_detections(msg, 0.0)
            while delivered:  # the service's inbox, between two frames
                kind, item = delivered.pop(0)
                parts.publisher.on_thumbnail(*item) if kind == "thumb" else fetcher.done(*item)
            parts.cameras.tick(0.0)

    feed(frames[:8])
    news = [e for e in parts.outputs.events if e.kind == "new"]
    assert len(news) == 2, parts.outputs.events
    for e in news:
        assert not e.thumbnail_jpeg
        assert e.thumbnail_note.startswith("the camera no longer held frame ") and "(3 tries)" in e.thumbnail_note
    answer["jpeg"] = b"\xff\xd8crop"
    feed(frames[8:])
    parts.cameras.flush_all()
    ends = [e for e in parts.outputs.events if e.kind == "end"]
    assert len(ends) == 2 and all(e.thumbnail_jpeg == b"\xff\xd8crop" and not e.thumbnail_note for e in ends)
    assert not fetcher.failures and not fetcher.pending  # nothing kept of ended tracks


def test_thumbnail_fetcher_asks_once_per_track_and_delivers_to_the_inbox():
    asked, delivered = [], []

    def query(selector, on_reply, on_done):
        asked.append(selector)
        on_reply(b"crop")
        on_reply(None)  # an error reply: nothing delivered
        on_done()

    counters: defaultdict[str, int] = defaultdict(int)
    fetcher = ThumbnailFetcher(query, Keys("vm"), delivered.append, counters)
    fetcher.request("cam0", "run1", 7, 3, 0.8, (1, 2, 3, 4))
    assert asked == ["vm/cam0/snapshot?seq=7;stream=run1;box=1.0,2.0,3.0,4.0"]
    assert delivered == [("thumb", ("cam0", 3, 0.8, b"crop")), ("thumb_done", (("cam0", 3), None))]
    fetcher.request("cam0", "run1", 8, 3, 0.9, (1, 2, 3, 4))
    assert len(asked) == 1  # still pending until its done is taken
    fetcher.done(("cam0", 3))
    fetcher.request("cam0", "run1", 8, 3, 0.9, (1, 2, 3, 4))
    assert len(asked) == 2 and counters["thumbnails_requested"] == 2


def test_cameras_refuse_past_the_limit_and_end_their_streams():
    parts = Parts(lossless=False)
    parts.cameras.policy = CameraPolicy(lossless=False, max_cameras=1)
    parts.cameras.on_detections(samples.detections([], camera_id="cam9", seq=0, stream="x"), 0.0)
    run(parts, scene()[:5])
    assert list(parts.state.cameras) == ["cam9"] and parts.counters["cameras_refused"] == 5
    status = samples.status("camera", "cam9", "end_of_stream", info={"last_seq": "oops"})
    assert parts.cameras.on_end_of_stream(status, 0.0) == "last_seq is not an integer"


def test_stats_name_every_camera():
    parts = Parts()
    run(parts, scene()[:10])
    counters: defaultdict[str, int] = defaultdict(int, frames_tracked=10)
    gauges: dict[str, float] = {}
    info: dict[str, str] = {}
    fill_stats(parts.state, counters, gauges, info)
    assert counters["tracked.cam0"] == 10 and counters["unique.cam0.person"] == 2
    assert info["stream.cam0"] == "run1" and gauges["active_tracks"] == 2.0


def test_history_answers_since_an_event_per_camera():
    history = EventHistory(3)
    for i in range(5):
        history.append(samples.event("new", i, event_id=i, camera_id="cam1" if i % 2 else "cam0"))
    assert [e.event_id for e in history.since("*", 2)] == [3, 4]
    assert [e.event_id for e in history.since("cam0", -1)] == [2, 4]
    assert len(history) == 3


def test_parts_without_a_state_folder_keep_nothing():
    parts = Parts()
    run(parts, scene()[:10])
    parts.checkpointer.save(parts.state, parts.history, 1.0)
    assert not parts.checkpointer.durable and not parts.state.dirty
    assert parts.state.cameras["cam0"].saved_below == 10  # what a live Ack would say anyway
