"""The default recording is a ROS 2 bag by rosbag2's own rules, read from its source
(github.com/ros2/rosbag2, commit 25304dd3):

- ``rosbag2_storage_mcap/src/mcap_storage.cpp``, ``MCAPStorage::read_metadata``: the summary's
  Statistics record is required (``statistics().value()``); every channel's schema id must name a
  Schema record, else "Could not find schema for topic"; the topic type is the schema's name, the
  serialization format the channel's message encoding; ``offered_qos_profiles`` and
  ``topic_type_hash`` come from the channel metadata. A file it writes has profile ``ros2``
  (``McapWriterOptions("ros2")``).
- ``rosbag2_storage/src/rosbag2_storage/qos.cpp``, ``convert<rclcpp::QoS>::decode``: each offered
  QoS profile needs history, reliability, durability, liveliness, depth (keep last), deadline,
  lifespan, liveliness_lease_duration ({sec, nsec}) and avoid_ros_namespace_conventions.
- ``rosbag2_storage/include/rosbag2_storage/yaml.hpp``, ``convert<BagMetadata>::decode``, and
  ``metadata_io.cpp`` (key ``rosbag2_bagfile_information``): the fields a bag folder's
  ``metadata.yaml`` must have for its version.
- The MCAP specification's ``ros2`` profile (foxglove/mcap ``docs/specification/profiles/ros2.md``):
  message encoding ``cdr``, schema encoding ``ros2msg``, ``offered_qos_profiles`` required.

The recording is made by the real ``visionmesh record`` of a real camera with depth
(``synthetic-rgbd``) plus results and events the test publishes, so that every kind of channel
is there; mcap-ros2-support (an independent decoder) then decodes every message with the
schema in the file, and rosbags opens the bag folder through its ``metadata.yaml``.
"""

from __future__ import annotations

import json
import signal
from pathlib import Path

import yaml
import zenoh
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from shared import messages as m
from shared.procs import wait_for
from tests import samples
from tests.depth.scene import write_scene_json

QOS_KEYS = {
    "history",
    "reliability",
    "durability",
    "liveliness",
    "depth",
    "deadline",
    "lifespan",
    "liveliness_lease_duration",
    "avoid_ros_namespace_conventions",
}
BAG_KEYS = {  # convert<BagMetadata>::decode, by the version that introduced them
    0: {"version", "storage_identifier", "duration", "starting_time", "message_count", "topics_with_message_count"},
    1: {"relative_file_paths"},
    3: {"compression_format", "compression_mode"},
    5: {"files"},
    6: {"custom_data"},
    8: {"ros_distro"},
}
TOPIC_KEYS = {"name", "type", "serialization_format", "offered_qos_profiles"}  # + type_description_hash from 7
EXPECTED = {
    "/cam0/image_raw/compressed": "sensor_msgs/msg/CompressedImage",  # a live camera: --images auto stores JPEG
    "/cam0/depth/image_raw": "sensor_msgs/msg/Image",
    "/cam0/camera_info": "sensor_msgs/msg/CameraInfo",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/cam0/detections": "vision_msgs/msg/Detection2DArray",
    "/cam0/tracks": "vision_msgs/msg/Detection2DArray",
    "/cam0/annotations": "foxglove_msgs/msg/ImageAnnotations",
    "/cam0/detections_3d": "vision_msgs/msg/Detection3DArray",
    "/cam0/tracks_3d": "vision_msgs/msg/Detection3DArray",
    "/cam0/events": "std_msgs/msg/String",
    "/stats/camera/cam0": "diagnostic_msgs/msg/DiagnosticArray",
}
FRAMES = 6


def check_qos(text: str, topic: str) -> None:
    profiles = yaml.safe_load(text)
    assert isinstance(profiles, list) and profiles, topic
    for profile in profiles:
        assert QOS_KEYS <= set(profile), (topic, set(QOS_KEYS) - set(profile))
        for key in ("deadline", "lifespan", "liveliness_lease_duration"):
            assert {"sec", "nsec"} <= set(profile[key]), (topic, key)
        assert isinstance(profile["history"], int) and profile["history"] == 1, topic  # keep last: depth read


def check_mcap_file(path: Path) -> dict[str, tuple[str, int, list]]:
    """rosbag2's reader rules and the ros2 profile on one file: {topic: (type, count, messages)}."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2", path
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, f"{path}: no Statistics record"
        topics: dict[str, tuple[str, int, list]] = {}
        for cid, channel in summary.channels.items():
            schema = summary.schemas.get(channel.schema_id)
            assert channel.schema_id != 0 and schema is not None, f"Could not find schema for topic {channel.topic}"
            assert channel.message_encoding == "cdr", channel.topic
            assert schema.encoding == "ros2msg" and schema.data, channel.topic
            pkg, kind, name = schema.name.split("/")
            assert pkg and kind == "msg" and name, schema.name
            assert "offered_qos_profiles" in channel.metadata, channel.topic
            check_qos(channel.metadata["offered_qos_profiles"], channel.topic)
            assert channel.metadata.get("topic_type_hash", "").startswith("RIHS01_"), channel.topic
            topics[channel.topic] = (schema.name, summary.statistics.channel_message_counts.get(cid, 0), [])
        for _, channel, _, decoded in reader.iter_decoded_messages():
            topics[channel.topic][2].append(decoded)
    return topics


def check_bag_folder(folder: Path) -> dict:
    doc = yaml.safe_load((folder / "metadata.yaml").read_text())
    info = doc["rosbag2_bagfile_information"]
    for since, keys in BAG_KEYS.items():
        if info["version"] >= since:
            assert keys <= set(info), set(keys) - set(info)
    assert info["storage_identifier"] == "mcap"
    for topic in info["topics_with_message_count"]:
        keys = TOPIC_KEYS | ({"type_description_hash"} if info["version"] >= 7 else set())
        assert keys <= set(topic["topic_metadata"]) and "message_count" in topic
        if info["version"] < 9:  # a string then, parsed as YAML
            check_qos(topic["topic_metadata"]["offered_qos_profiles"], topic["topic_metadata"]["name"])
    for f in info["files"]:
        assert {"path", "starting_time", "duration", "message_count"} <= set(f)
    assert all((folder / p).is_file() for p in info["relative_file_paths"])
    return info


def publish_results(session: zenoh.Session, stamps: list[int]) -> None:
    """Detections and Tracks with 3D positions for the camera's frames, one event, one foreign message."""
    pubs = {
        kind: session.declare_publisher(f"vm/cam0/{kind}", encoding=zenoh.Encoding(t.wire_encoding()))
        for kind, t in (("detections", m.Detections), ("tracks", m.Tracks), ("events", m.TrackEvent))
    }
    for seq, stamp in enumerate(stamps):
        box = (100.0, 80.0, 180.0, 300.0)
        person = samples.person(box, position_m=(0.1, 0.2, 2.5), size_m=(0.5, 1.7))
        track = samples.track(1, box, position_m=(0.1, 0.2, 2.5), size_m=(0.5, 1.7))
        pubs["detections"].put(m.encode(samples.detections([person], seq=seq, stamp_ns=stamp)))
        pubs["tracks"].put(m.encode(samples.tracks([track], seq=seq, stamp_ns=stamp)))
    pubs["events"].put(m.encode(samples.event("new", 1, stamp_ns=stamps[0])))
    session.put("vm/cam0/foreign", b"not a visionmesh message")


def written_all(mesh, instance: str, least: int) -> bool:
    c = mesh.stats("tool", instance).counters
    return c.get("received", 0) >= least and c.get("written", 0) >= c.get("received", 0)


def test_the_default_recording_is_a_ros2_bag_by_rosbag2s_rules(mesh, tmp_path, shared_data):
    out, folder = tmp_path / "run.mcap", tmp_path / "bag"
    world = write_scene_json(tmp_path / "scene.json", shared_data / "images", "camA", people=1)
    names = ("rec-file", "rec-folder")
    recorders = [mesh.start(name, "record", str(path), "--instance", name) for name, path in zip(names, (out, folder))]
    for name, rec in zip(names, recorders):
        mesh.wait_ready("tool", name, proc=rec)
    cam = mesh.start(
        *("camera", "camera", "--source", f"synthetic-rgbd:{world}"),
        *("--fps", "5", "--max-frames", str(FRAMES), "--no-loop"),
    )
    assert cam.wait(60) == 0, cam.log()[-3000:]
    publish_results(mesh.session, [1_700_000_000_000_000_000 + i * 200_000_000 for i in range(FRAMES)])
    least = 2 * FRAMES + 2  # the results, the event and the foreign message, at least
    for name in names:
        wait_for(lambda name=name: written_all(mesh, name, least), 20, what=f"{name} writes what it received")
    assert mesh.stats("tool", "rec-file").counters.get("unknown_encoding", 0) >= 1  # counted, not recorded
    for rec in recorders:
        rec.popen.send_signal(signal.SIGINT)
    for rec in recorders:
        assert rec.wait(20) == 0, rec.log()[-3000:]

    topics = check_mcap_file(out)
    assert {t: topics[t][0] for t in EXPECTED if t in topics} == EXPECTED, sorted(topics)
    assert 0 < topics["/cam0/image_raw/compressed"][1] <= FRAMES and 0 < topics["/cam0/depth/image_raw"][1] <= FRAMES
    assert topics["/cam0/tracks_3d"][1] == FRAMES  # the results the test sent, after the camera's info
    assert not any(t.startswith("vm/") for t in topics), "exact channels only with --exact"
    optical = "cam0_optical_frame"  # services/ros2/frames.py: the scene's own name for it is renamed
    assert json.loads(world.read_text())["optical_frame"] == "camA_optical_frame"
    for topic in ("/cam0/image_raw/compressed", "/cam0/depth/image_raw", "/cam0/camera_info", "/cam0/detections"):
        assert {msg.header.frame_id for msg in topics[topic][2]} == {optical}, topic
    tf = topics["/tf_static"][2][0].transforms[0]
    assert tf.child_frame_id == optical and tf.header.frame_id == "base_link"
    boxes = topics["/cam0/tracks_3d"][2][0]
    assert boxes.header.frame_id in (optical, "base_link") and boxes.detections[0].id == "1"
    event = topics["/cam0/events"][2][0].data
    assert '"kind":"new"' in event and "thumbnail_jpeg" not in event

    info = check_bag_folder(folder)
    files = [folder / p for p in info["relative_file_paths"]]
    counted = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    per_file = [check_mcap_file(f) for f in files]
    assert counted == {t: sum(f[t][1] for f in per_file if t in f) for t in counted}
    assert info["message_count"] == sum(counted.values())

    from rosbags.highlevel import AnyReader

    with AnyReader([folder]) as bag:  # the bag folder opens through its metadata.yaml
        assert {c.topic: c.msgtype for c in bag.connections} == {t: v[0] for t, v in per_file[0].items()}
        assert sum(1 for _ in bag.messages()) == info["message_count"]
