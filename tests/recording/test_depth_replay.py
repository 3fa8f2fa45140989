"""Depth in recordings. A ``ros2 bag``-style MCAP with colour, aligned depth and camera_info
(written here with rosbags' Writer from the synthetic RGB-D scene, whose 3D truth is known) is an
RGB-D camera source: the real detector gives each person a position within 2% of range or 3 cm.
A recording of a ``synthetic-rgbd`` camera has depth and camera_info channels that ROS tools
decode, and replays with its depth."""

from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import StoragePlugin, Writer

from services.sources.recording import RecordingSource
from services.sources.synthetic_rgbd import Scene
from shared import messages as m
from shared import rosmsg
from shared.procs import wait_for
from shared.settings import UsageError
from tests import samples
from tests.depth.scene import INTRINSICS, scene, write_scene_json

FRAMES = 8
PERIOD_NS = 100_000_000
BASE_NS = 1_700_000_000_000_000_000
PEOPLE = 2  # the two crops the model scores above its threshold (as tests/depth)


def two_people(shared_data) -> Scene:
    world = scene(shared_data / "images", "camA", noise=0.004, holes=0.02)
    world.figures = world.figures[:PEOPLE]
    return world


def write_rgbd_bag(path, world: Scene, depth_topics=("/front/depth/image_raw",)) -> list:
    """Colour, depth (3 ms after its colour frame, logged after it) and a camera_info topic, built
    from rosbags' own types; returns the truth of each frame."""
    store = rosmsg.typestore("jazzy")
    image_t, info_t = store.types[rosmsg.IMAGE], store.types["sensor_msgs/msg/CameraInfo"]
    intr = world.intrinsics
    truths = []
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        colour = writer.add_connection("/front/image_raw", rosmsg.IMAGE, typestore=store)
        depths = [writer.add_connection(t, rosmsg.IMAGE, typestore=store) for t in depth_topics]
        info = writer.add_connection("/front/camera_info", "sensor_msgs/msg/CameraInfo", typestore=store)
        k = np.array([intr.fx, 0, intr.cx, 0, intr.fy, intr.cy, 0, 0, 1], np.float64)
        p = np.array([intr.fx, 0, intr.cx, 0, 0, intr.fy, intr.cy, 0, 0, 0, 1, 0], np.float64)
        roi = store.types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        writer.write(
            info,
            BASE_NS - 1,
            bytes(
                rosmsg.serialize(
                    info_t(
                        header=rosmsg.header(BASE_NS, "front"),
                        height=intr.height,
                        width=intr.width,
                        distortion_model=intr.distortion_model,
                        d=np.array(intr.d, np.float64),
                        k=k,
                        r=np.eye(3).ravel(),
                        p=p,
                        binning_x=0,
                        binning_y=0,
                        roi=roi,
                    ),
                    "sensor_msgs/msg/CameraInfo",
                )
            ),
        )
        for i in range(FRAMES):
            stamp = BASE_NS + i * PERIOD_NS
            img, depth, truth = world.render(i * PERIOD_NS / 1e9, i)
            truths.append((img, depth, truth))
            h, w = depth.shape
            writer.write(
                colour,
                stamp,
                bytes(
                    rosmsg.serialize(
                        image_t(
                            header=rosmsg.header(stamp, "front"),
                            height=h,
                            width=w,
                            encoding="bgr8",
                            is_bigendian=0,
                            step=w * 3,
                            data=img.reshape(-1),
                        ),
                        rosmsg.IMAGE,
                    )
                ),
            )
            for conn in depths:
                writer.write(
                    conn,
                    stamp + 4_000_000,
                    bytes(
                        rosmsg.serialize(
                            image_t(
                                header=rosmsg.header(stamp + 3_000_000, "front"),
                                height=h,
                                width=w,
                                encoding="16UC1",
                                is_bigendian=0,
                                step=w * 2,
                                data=depth.view(np.uint8).reshape(-1),
                            ),
                            rosmsg.IMAGE,
                        )
                    ),
                )
    return truths


def test_a_bag_with_depth_and_camera_info_is_an_rgbd_source(tmp_path, shared_data):
    truths = write_rgbd_bag(tmp_path / "bag", two_people(shared_data))
    source = RecordingSource(str(tmp_path / "bag"))  # topics chosen: the one obvious pair
    assert (source.topic, source.depth_topic, source.info_topic) == (
        "/front/image_raw",
        "/front/depth/image_raw",
        "/front/camera_info",
    )
    source.realtime = False
    for img, depth, _ in truths:
        assert np.array_equal(source.read(), img)
        assert source.depth.dtype == np.uint16 and np.array_equal(source.depth, depth)
        assert source.camera_info == INTRINSICS
    assert source.pairer.paired == FRAMES and not source.pairer.misses


def test_several_depth_topics_are_named_in_the_spec(tmp_path, shared_data):
    write_rgbd_bag(tmp_path / "bag", two_people(shared_data), ("/front/depth/image_raw", "/front/depth/registered"))
    with pytest.raises(UsageError, match="several depth topics"):
        RecordingSource(str(tmp_path / "bag"))
    source = RecordingSource(
        f"{tmp_path / 'bag'}#/front/image_raw&depth=/front/depth/registered&camera_info=/front/camera_info"
    )
    assert (source.depth_topic, source.info_topic) == ("/front/depth/registered", "/front/camera_info")
    with pytest.raises(UsageError, match="no depth topic"):
        RecordingSource(f"{tmp_path / 'bag'}#depth=/front/camera_info")


def test_a_bag_with_depth_gives_detections_in_3d(mesh, tmp_path, shared_data, yolox_model):
    truths = write_rgbd_bag(tmp_path / "bag", two_people(shared_data))
    lock = threading.Lock()
    got: list[m.Detections] = []

    def on_detections(sample):
        with lock:
            got.append(m.decode(sample.payload.to_bytes(), m.Detections))

    sub = mesh.session.declare_subscriber("vm/cam0/detections", on_detections)
    try:
        mesh.start("detector", "detector", "--model", str(yolox_model), "--classes", "person", "--flow", "lossless")
        mesh.wait_ready("detector", "*", timeout=60)
        cam = mesh.start("camera", "camera", "--source", str(tmp_path / "bag"), "--flow", "lossless", "--no-loop")
        assert cam.wait(60) == 0, cam.log()[-3000:]
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and len(got) < FRAMES:
            time.sleep(0.1)
    finally:
        sub.undeclare()
    with lock:
        results = sorted(got, key=lambda d: d.seq)
    assert [d.seq for d in results] == list(range(FRAMES))
    errors: dict[int, list[float]] = {}
    for dets, (_, _, truth) in zip(results, truths):
        truth_opt = np.array([t.position_optical for t in truth])
        for det in dets.detections:
            assert det.position_m is not None and det.position_frame == "cam0_optical_frame", det
            who = int(np.linalg.norm(truth_opt - det.position_m, axis=1).argmin())
            errors.setdefault(who, []).append(float(np.linalg.norm(truth_opt[who] - det.position_m)))
    assert sorted(errors) == list(range(PEOPLE)), errors
    for who, errs in errors.items():
        range_m = float(np.linalg.norm(truths[0][2][who].position_optical))
        allowed = max(0.02 * range_m, 0.03)
        print(f"person {who} at {range_m:.2f} m: median error {np.median(errs):.3f} m (allowed {allowed:.3f})")
        assert np.median(errs) <= allowed


def test_a_recorded_rgbd_run_has_ros_depth_and_camera_info_and_replays_with_depth(mesh, tmp_path, shared_data):
    out, exact = tmp_path / "rgbd.mcap", tmp_path / "rgbd_exact.mcap"  # a ROS 2 bag, and --exact
    world = write_scene_json(tmp_path / "scene.json", shared_data / "images", "camA", people=PEOPLE)
    recs = {
        name: mesh.start(name, "record", str(path), "--images", "raw", "--instance", name, *flags)
        for name, path, flags in (("rec", out, ()), ("rec-exact", exact, ("--exact",)))
    }
    for name, rec in recs.items():
        mesh.wait_ready("tool", name, proc=rec)
    cam = mesh.start(
        "camera", "camera", "--source", f"synthetic-rgbd:{world}", "--fps", "5", "--max-frames", "6", "--no-loop"
    )
    assert cam.wait(30) == 0, cam.log()[-3000:]
    for name in recs:
        wait_for(lambda name=name: mesh.stats("tool", name).counters.get("written", 0) >= 14, 10)
    for rec in recs.values():
        rec.popen.send_signal(signal.SIGINT)
    for rec in recs.values():
        assert rec.wait(15) == 0, rec.log()[-3000:]

    exact_depth, ros_depth, infos = {}, {}, []
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        channels = {c.topic: c for c in reader.get_summary().channels.values()}
        schemas = reader.get_summary().schemas
        assert schemas[channels["/cam0/depth/image_raw"].schema_id].name == "sensor_msgs/msg/Image"
        assert schemas[channels["/cam0/camera_info"].schema_id].name == "sensor_msgs/msg/CameraInfo"
        assert "offered_qos_profiles" in channels["/cam0/camera_info"].metadata
        for _, channel, _message, ros in reader.iter_decoded_messages(
            topics=["/cam0/depth/image_raw", "/cam0/camera_info"]
        ):
            if channel.topic == "/cam0/camera_info":
                infos.append(ros)
            else:
                assert ros.encoding == "16UC1" and ros.step == ros.width * 2
                stamp = ros.header.stamp.sec * 1_000_000_000 + ros.header.stamp.nanosec
                ros_depth[stamp] = np.frombuffer(bytes(ros.data), "<u2").reshape(ros.height, ros.width)
    with open(exact, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=["vm/cam0/depth"]):
            depth = m.decode(message.data, m.DepthFrame)
            exact_depth[depth.stamp_ns] = np.frombuffer(depth.data, np.uint16).reshape(depth.height, depth.width)
    assert len(exact_depth) == 6 and exact_depth.keys() == ros_depth.keys()
    assert all(np.array_equal(exact_depth[s], ros_depth[s]) for s in exact_depth)
    assert infos and list(infos[0].k) == [525.0, 0, 319.5, 0, 525.0, 239.5, 0, 0, 1]
    assert list(infos[0].d) == pytest.approx(list(INTRINSICS.d))
    assert infos[0].distortion_model == "plumb_bob" and infos[0].header.frame_id == "cam0_optical_frame"

    from rosbags.highlevel import AnyReader

    with AnyReader([out]) as bag:  # rosbags (ROS tools' stand-in) reads them too
        conns = [c for c in bag.connections if c.topic in ("/cam0/depth/image_raw", "/cam0/camera_info")]
        decoded = [bag.deserialize(raw, c.msgtype) for c, _, raw in bag.messages(connections=conns)]
    assert sum(getattr(d, "encoding", "") == "16UC1" for d in decoded) == 6
    assert any(list(getattr(d, "k", [])) == list(infos[0].k) for d in decoded)

    topics = {
        exact: ("vm/cam0/frame", "vm/cam0/depth", "vm/cam0/camera_info"),
        out: ("/cam0/image_raw", "/cam0/depth/image_raw", "/cam0/camera_info"),
    }
    for path, want in topics.items():  # either recording replays as an RGB-D source
        source = RecordingSource(str(path))
        assert (source.topic, source.depth_topic, source.info_topic) == want
        source.realtime = False
        for _ in range(6):
            source.read()
            assert np.array_equal(source.depth, exact_depth[source.stamp_ns])
            assert source.camera_info == INTRINSICS
            # the exact CameraInfo carries the extrinsics; the ROS bag has them on /tf_static instead
            assert (source.transform.parent_frame if path == exact else source.transform) == (
                "base_link" if path == exact else None
            )


def test_a_lossless_recording_pairs_each_consumers_frames_with_the_cameras_depth(tmp_path):
    """Lossless frames are recorded per consumer (``vm/cam0/frame/<consumer>``); the depth beside
    them is the camera's (``vm/cam0/depth``). Written here through the recorder's own Mirror."""
    import foxglove

    from services.recorder.convert import Mirror

    ctx = foxglove.Context()
    writer = foxglove.open_mcap(tmp_path / "lossless.mcap", context=ctx)
    mirror = Mirror(ctx, images="raw", exact=True)
    rng = np.random.default_rng(1)
    depths = {}
    for seq in range(4):
        stamp = BASE_NS + seq * PERIOD_NS
        depth = rng.integers(1, 5000, (6, 8), np.uint16)
        depths[stamp] = depth
        for msg, key in (
            (
                m.DepthFrame(
                    camera_id="cam0",
                    seq=seq,
                    stamp_ns=stamp,
                    width=8,
                    height=6,
                    encoding="16UC1",
                    data=memoryview(depth).cast("B"),
                ),
                "vm/cam0/depth",
            ),
            (
                samples.bgr_frame(np.zeros((6, 8, 3), np.uint8), seq=seq, stamp_ns=stamp),
                f"vm/cam0/frame/detector-{seq % 2}",
            ),
        ):
            mirror.handle(key, type(msg).wire_encoding(), m.encode(msg), stamp + 1000)
    writer.close()
    source = RecordingSource(str(tmp_path / "lossless.mcap"))
    assert (source.topic, source.depth_topic, source.info_topic) == ("vm/cam0/frame", "vm/cam0/depth", "")
    source.realtime = False
    for _ in range(4):
        source.read()
        assert np.array_equal(source.depth, depths[source.stamp_ns])
