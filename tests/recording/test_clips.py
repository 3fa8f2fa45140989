"""Clips per event (#30): ``visionmesh record --clips DIR`` writes a clip per track (new → end)
and per zone event with pre- and post-roll, as a ROS 2 bag MCAP (or MP4), indexes them in
``clips.jsonl`` and keeps the folder within its budget, the oldest deleted first."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import cv2
import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from services.recorder.clip_files import Mp4Clip
from services.recorder.clip_index import ClipFolder, ClipRecord, track_clip, zone_clip
from services.recorder.clips import ClipMaker
from shared import messages as m
from shared.procs import wait_for
from tests import samples

S = 1_000_000_000


def clip_frame_stamps(path: Path) -> list[int]:
    """The stamps of a clip's image messages, read back with the mcap reader (ROS 2 decoded)."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert reader.get_header().profile == "ros2" and summary is not None
        topics = [c.topic for c in summary.channels.values() if c.topic.startswith("/cam0/image_raw")]
        return sorted(
            ros.header.stamp.sec * S + ros.header.stamp.nanosec
            for _, _, _, ros in reader.iter_decoded_messages(topics=topics)
        )


def index(folder: Path) -> list[dict]:
    path = folder / "clips.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def test_a_recorder_writes_a_clip_per_track_and_zone_event(mesh, tmp_path):
    """A real camera (synthetic source) and a real recorder; the test publishes the events."""
    clips = tmp_path / "clips"
    stamps: list[int] = []
    lock = threading.Lock()

    def on_frame(sample) -> None:
        frame = m.decode(sample.payload.to_bytes(), m.Frame, str(sample.encoding))
        with lock:
            stamps.append(frame.stamp_ns)

    sub = mesh.session.declare_subscriber("vm/cam0/frame", on_frame)
    recorder = mesh.start("record", "record", "--clips", str(clips), "--pre-roll-s", "1", "--post-roll-s", "1.5")
    mesh.wait_ready("tool", "*", proc=recorder)
    camera = mesh.start("camera", "camera", "--source", "synthetic:160x120", "--fps", "20")
    wait_for(lambda: len(stamps) >= 60, 60, step=0.2, what="60 frames", procs=[camera, recorder])
    with lock:
        zone_at, new_at, end_at = stamps[45], stamps[42], stamps[50]
    zone = m.ZoneEvent(camera_id="cam0", tracker="t#1", kind="cross", zone="door", direction="in", track_id=3,
                       label="person", seq=123, stamp_ns=zone_at)  # fmt: skip
    new = samples.event("new", 3, stamp_ns=new_at, first_seen_ns=new_at, last_seen_ns=new_at, event_id=7,
                        tracker="t#1")  # fmt: skip
    end = samples.event("end", 3, stamp_ns=end_at, first_seen_ns=new_at, last_seen_ns=end_at, event_id=9,
                        tracker="t#1")  # fmt: skip
    for ev, key in ((new, "vm/cam0/events"), (zone, "vm/cam0/zones"), (end, "vm/cam0/events")):
        mesh.session.put(key, m.encode(ev), encoding=type(ev).wire_encoding())
    wait_for(lambda: len(index(clips)) == 2, 60, step=0.3, what="two clips in the index", procs=[camera, recorder])
    camera.stop()
    sub.undeclare()
    records = {r["kind"]: r for r in index(clips)}
    assert records["track"]["file"] == track_clip("cam0", "t#1", 3) == "track_cam0_t-1_3.mcap"
    assert records["track"]["event_ids"] == [7, 9] and records["track"]["camera_id"] == "cam0"
    assert records["zone"]["file"] == zone_clip("cam0", "t#1", "door", "cross", "in", 3, 123)
    assert records["zone"]["zone"] == "door" and records["zone"]["direction"] == "in"
    with lock:
        seen = sorted(set(stamps))
    windows = {"track": (new_at - 1 * S, end_at + int(1.5 * S)), "zone": (zone_at - 1 * S, zone_at + int(1.5 * S))}
    for kind, (start, stop) in windows.items():
        record = records[kind]
        assert (record["start_ns"], record["end_ns"]) == (start, stop)
        expected = [s for s in seen if start <= s <= stop]
        assert len(expected) >= 40  # 20 fps: at least 2.5 s of frames
        assert clip_frame_stamps(clips / record["file"]) == expected, kind
        assert record["frames"] == len(expected) and record["bytes"] == (clips / record["file"]).stat().st_size
    (zone_json,) = clip_strings(clips / records["zone"]["file"], "/cam0/zone_events")
    assert json.loads(zone_json) == m.to_builtins(zone)  # the event itself, as the ROS 2 bridge sends it
    assert [json.loads(e)["kind"] for e in clip_strings(clips / records["track"]["file"], "/cam0/events")] == [
        "new",
        "end",
    ]


def clip_strings(path: Path, topic: str) -> list[str]:
    """The std_msgs/String messages of ``topic`` in a clip."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [ros.data for _, _, _, ros in reader.iter_decoded_messages(topics=[topic])]


def test_a_recorder_writes_mp4_clips_within_its_budget(mesh, tmp_path):
    """Real processes: two zone events as MP4 clips, with a budget one clip fills: the older goes."""
    clips = tmp_path / "clips"
    stamps: list[int] = []
    sub = mesh.session.declare_subscriber(
        "vm/cam0/frame", lambda s: stamps.append(m.decode(s.payload.to_bytes(), m.Frame, str(s.encoding)).stamp_ns)
    )
    recorder = mesh.start("record", "record", "--clips", str(clips), "--clip-format", "mp4", "--clip-fps", "20",
                          "--pre-roll-s", "0.5", "--post-roll-s", "0.5", "--clips-max-mb", "0.000001")  # fmt: skip
    mesh.wait_ready("tool", "*", proc=recorder)
    camera = mesh.start("camera", "camera", "--source", "synthetic:160x120", "--fps", "20")
    wait_for(lambda: len(stamps) >= 50, 60, step=0.2, what="50 frames", procs=[camera, recorder])
    first_at, second_at = stamps[30], stamps[45]
    for seq, at in ((1, first_at), (2, second_at)):
        ev = m.ZoneEvent(camera_id="cam0", tracker="t#1", kind="enter", zone="bay", track_id=1, label="person",
                         seq=seq, stamp_ns=at)  # fmt: skip
        mesh.session.put("vm/cam0/zones", m.encode(ev), encoding=m.ZoneEvent.wire_encoding())
    (token,) = mesh.live_tokens("tool")
    instance = token.rsplit("/", 1)[-1]
    wait_for(lambda: mesh.stats("tool", instance).counters.get("clips_written") == 2, 60, step=0.3,
             what="two clips", procs=[camera, recorder])  # fmt: skip
    camera.stop()
    sub.undeclare()
    assert mesh.stats("tool", instance).counters["clips_deleted"] == 1
    (kept,) = index(clips)
    assert kept["seq"] == 2 and sorted(p.name for p in clips.glob("*.mp4")) == [kept["file"]]
    assert kept["file"] == zone_clip("cam0", "t#1", "bay", "enter", "", 1, 2, "mp4")
    expected = [t for t in sorted(set(stamps)) if second_at - S // 2 <= t <= second_at + S // 2]
    video = cv2.VideoCapture(str(clips / kept["file"]))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == kept["frames"] == len(expected) >= 15
    video.release()


def _frame(seq: int, stamp_ns: int) -> tuple[str, str, bytes, int]:
    frame = samples.bgr_frame(np.full((48, 64, 3), seq % 255, np.uint8), seq=seq, stamp_ns=stamp_ns)
    return "vm/cam0/frame", m.Frame.wire_encoding(), m.encode(frame), stamp_ns


def test_mp4_clips_hold_the_window_and_the_budget_deletes_the_oldest(tmp_path):
    """In process: 10 fps frames, three zone events; the folder's budget keeps two clips."""
    counters: dict[str, int] = {}
    folder = ClipFolder(tmp_path, max_bytes=0, max_age_s=0, counters=counters)
    maker = ClipMaker(folder, lambda path: Mp4Clip(path, 10.0), "mp4", 0.5, 0.3, counters)
    events = {20: 1, 40: 2, 60: 3}  # frame seq -> zone event seq
    for seq in range(100):
        stamp = seq * S // 10
        maker.handle(*_frame(seq, stamp))
        if seq in events:
            ev = m.ZoneEvent(camera_id="cam0", tracker="t", kind="enter", zone="bay", track_id=1, label="person",
                             seq=events[seq], stamp_ns=stamp)  # fmt: skip
            maker.handle("vm/cam0/zones", m.ZoneEvent.wire_encoding(), m.encode(ev), stamp)
    maker.close()
    records = folder.records
    assert [r.seq for r in records] == [1, 2, 3] and counters["clips_written"] == 3
    for r in records:
        video = cv2.VideoCapture(str(tmp_path / r.file))
        assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == r.frames == 9  # 0.5 s before to 0.3 s after, 10 fps
        video.release()
    sizes, oldest = [r.bytes for r in records], records[0].file
    folder.max_bytes = sizes[1] + sizes[2]
    assert folder.keep_budget() == 1 and counters["clips_deleted"] == 1
    assert not (tmp_path / oldest).exists()
    assert [r["seq"] for r in index(tmp_path)] == [2, 3]
    folder.max_age_s = 60
    assert folder.keep_budget(now_ns=folder.records[-1].written_ns + 61 * S) == 2
    assert counters["clips_deleted"] == 3 and index(tmp_path) == [] and not list(tmp_path.glob("*.mp4"))


def test_the_index_survives_a_restart_and_skips_torn_lines(tmp_path):
    counters: dict[str, int] = {}
    folder = ClipFolder(tmp_path, 0, 0, counters)
    (tmp_path / "a.mcap").write_bytes(b"x" * 10)
    folder.add(ClipRecord("a.mcap", "zone", "cam0", "t", 1, "person", 0, 1, bytes=10))
    with (tmp_path / "clips.jsonl").open("a") as f:
        f.write('{"file": "torn')
    again = ClipFolder(tmp_path, 5, 0, counters)
    assert [r.file for r in again.records] == ["a.mcap"]
    (tmp_path / "b.mcap").write_bytes(b"x" * 10)
    again.add(ClipRecord("b.mcap", "zone", "cam0", "t", 2, "person", 0, 1, bytes=10))
    assert [r.file for r in again.records] == ["b.mcap"] and not (tmp_path / "a.mcap").exists()
