"""Record a lossless demo run, read it back with independent readers (mcap + mcap-ros2-support,
rosbags), and replay it lossless: the same tracks come out. The default recording (a ROS 2 bag,
``--images auto``: lossless frames as they came) replays from its ROS images; the ``--exact`` one
is what ``visionmesh play`` republishes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from shared import messages as m
from tests.harness import Proc, visionmesh
from tests.recording.runs import CAMERA_ARGS, VIDEO, Inbox, lossless_up, track_rows

ROS_TOPICS = {
    "/cam0/image_raw": "sensor_msgs/msg/Image",
    "/cam0/detections": "vision_msgs/msg/Detection2DArray",
    "/cam0/tracks": "vision_msgs/msg/Detection2DArray",
    "/cam0/annotations": "foxglove_msgs/msg/ImageAnnotations",
}


@pytest.fixture(scope="module")
def original(tmp_path_factory, shared_data):
    """The recorded run: its default recording (lossless: exact pixels), tracks and detections."""
    tmp = tmp_path_factory.mktemp("original")
    out = tmp / "run.mcap"
    run = lossless_up(
        tmp,
        shared_data,
        str(shared_data / VIDEO),
        CAMERA_ARGS,
        record_to=out,
        also_record={exact_file(out): ("--exact",)},
    )
    assert run.summary["frames_in"] == 60 and len(run.tracks) == 60, run.summary
    assert any(t.tracks for t in run.tracks), "the stretch has a person in it"
    return out, run


def exact_file(path: Path) -> Path:
    return path.with_name("exact.mcap")


def stamp(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def box_of(det) -> list[float]:
    c, sx, sy = det.bbox.center.position, det.bbox.size_x, det.bbox.size_y
    return [c.x - sx / 2, c.y - sy / 2, c.x + sx / 2, c.y + sy / 2]


def test_mcap_reader_sees_the_ros2_profile(original):
    path, run = original
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        for topic, typename in ROS_TOPICS.items():
            channel = channels[topic]
            schema = summary.schemas[channel.schema_id]
            assert (schema.name, schema.encoding, channel.message_encoding) == (typename, "ros2msg", "cdr")
            qos = yaml.safe_load(channel.metadata["offered_qos_profiles"])
            assert qos[0]["history"] == 1 and qos[0]["reliability"] in (1, 2), qos
        decoded: dict[str, list] = {t: [] for t in ROS_TOPICS}
        for _, channel, _, msg in reader.iter_decoded_messages(topics=list(ROS_TOPICS)):
            decoded[channel.topic].append(msg)
    images = decoded["/cam0/image_raw"]
    assert len(images) == run.summary["frames_in"]
    image_stamps = {stamp(i.header) for i in images}
    assert {(i.width, i.height, i.encoding) for i in images} == {(768, 432, "bgr8")}
    assert len(decoded["/cam0/annotations"]) == len(images)
    annotated = 0
    for ann in decoded["/cam0/annotations"]:
        texts = ann.texts
        for item in [*ann.points, *texts]:
            assert item.timestamp.sec * 1_000_000_000 + item.timestamp.nanosec in image_stamps
            annotated += 1
    assert annotated > 0
    by_stamp = {d.stamp_ns: d for d in run.detections}
    assert len(decoded["/cam0/detections"]) == len(run.detections) == len(images)
    for array in decoded["/cam0/detections"]:
        original_dets = by_stamp[stamp(array.header)]
        assert [d.results[0].hypothesis.class_id for d in array.detections] == [
            d.label for d in original_dets.detections
        ]
        for got, want in zip(array.detections, original_dets.detections):
            assert box_of(got) == pytest.approx(want.box, abs=1e-9)
            assert got.results[0].hypothesis.score == pytest.approx(want.score, abs=1e-12)


def test_rosbags_reads_the_recording(original):
    from rosbags.highlevel import AnyReader

    path, run = original
    with AnyReader([Path(path)]) as reader:
        conns = [c for c in reader.connections if c.topic in ROS_TOPICS]
        assert {c.topic: c.msgtype for c in conns} == ROS_TOPICS
        counts = {t: 0 for t in ROS_TOPICS}
        boxes = []
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] += 1
            if conn.topic == "/cam0/tracks":
                boxes.append((stamp(msg.header), [(int(d.id), box_of(d)) for d in msg.detections]))
    assert counts == {t: run.summary["frames_in"] for t in ROS_TOPICS}
    want = [(t.stamp_ns, [(x.track_id, x.box) for x in t.tracks]) for t in run.tracks]
    assert [s for s, _ in sorted(boxes)] == [s for s, _ in want]
    for (_, got), (_, exp) in zip(sorted(boxes), want):
        assert [i for i, _ in got] == [i for i, _ in exp]
        for (_, b), (_, e) in zip(got, exp):
            assert b == pytest.approx(e, abs=1e-9)


def test_lossless_replay_gives_the_same_tracks(original, tmp_path, shared_data):
    path, run = original
    replay = lossless_up(tmp_path, shared_data, str(path))
    assert replay.summary["frames_in"] == run.summary["frames_in"]
    assert replay.summary["unique"] == run.summary["unique"]
    assert track_rows(replay.tracks) == track_rows(run.tracks)


def test_play_republishes_the_recorded_messages_as_they_were(original, mesh):
    path, run = original
    tracks = Inbox(mesh.session, "vm/cam0/tracks", m.Tracks)
    play = mesh.start("play", "play", str(exact_file(path)), "vm/cam0/tracks", "--rate", "4")
    assert play.wait(60) == 0, play.log()
    got = tracks.wait_for(len(run.tracks), 5)
    assert [m.encode(t) for t in got] == [m.encode(t) for t in run.tracks]


def test_detect_reads_a_recording(original, tmp_path, yolox_model):
    path, run = original
    out = tmp_path / "det.jsonl"
    proc = Proc(
        "detect",
        visionmesh("detect", f"{path}#/cam0/image_raw", "--model", str(yolox_model), "--json-out", str(out)),
        tmp_path,
    )
    assert proc.wait(120) == 0, proc.log()
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["frame"] for r in rows] == list(range(1, run.summary["frames_in"] + 1))  # detect counts from 1
    assert [[d["label"] for d in r["detections"]] for r in rows] == [
        [d.label for d in dets.detections] for dets in run.detections
    ]
