"""Depth to 3D with a stand-in ROS 2 robot: an RGB-D camera node (Image, aligned 16UC1 depth,
CameraInfo, as realsense2_camera with align_depth) rendering a scene of known geometry
(tests/depth/scene.py), the ros2: source pairing them, and the bridge's Detection3DArray and
/tf_static received by stand-in ROS nodes written from the documented format (tests/ros2/stand_in.py)."""

from __future__ import annotations

import numpy as np
import zenoh
import zenoh.ext

from services.sources.source import open_source
from shared import messages as m
from shared.procs import wait_for
from tests.depth.scene import PEOPLE_BASE, camera_pose, extrinsics_text, scene
from tests.harness import client_config, free_port
from tests.ros2.robot_run import read_until, robot, up_against
from tests.ros2.stand_in import (
    BASE_STAMP,
    DET3D_DDS,
    DET3D_HASH,
    INFO_DDS,
    INFO_HASH,
    TF_DDS,
    TF_HASH,
    TS,
    FakeNode,
    FakeRGBDCamera,
    Received,
    register_vision_msgs,
    stamp_of,
)

SPEC = (
    "ros2:/camera/color/image_raw?depth=/camera/aligned_depth_to_color/image_raw&camera_info=/camera/color/camera_info"
)
CAMERA = "camA"  # the scene's camera pose (scipy-built) that the pipeline's camera is given


def test_source_pairs_depth_and_camera_info(shared_data):
    world = scene(shared_data / "images", CAMERA)
    with robot("realsense", lambda node: FakeRGBDCamera(node, world, frames=2)) as bot:
        source = open_source(f"{SPEC}&endpoint={bot.endpoint}")
        try:

            def paired(img):
                if source.depth is not None and source.camera_info is not None:
                    return img, source.depth, source.stamp_ns
                return None

            got = read_until(source, 3, keep=paired)
            assert len(got) == 3, source.depth_misses
            for img, depth, stamp in got:
                colour, depth_mm = bot.camera.rendered[(stamp - BASE_STAMP) // (200_000_000) % 2]
                assert np.array_equal(img, colour) and np.array_equal(depth, depth_mm)  # the same stamp's
                assert depth.dtype == np.uint16
            assert source.camera_info == world.intrinsics
        finally:
            source.close()


def test_pipeline_publishes_detections_3d_and_tf_static(shared_data, tmp_path):
    register_vision_msgs()
    door = f"tcp/127.0.0.1:{free_port()}"
    world = scene(shared_data / "images", CAMERA)
    settings = tmp_path / "vm.toml"
    settings.write_text(f'[camera]\nextrinsics = "{extrinsics_text(CAMERA)}"\nbase_frame = "base_link"\n')
    with robot("realsense", lambda node: FakeRGBDCamera(node, world), "rviz") as bot:
        rviz, camera, endpoint = bot.nodes["rviz"], bot.camera, bot.endpoint
        flags = ("--settings", str(settings), "--classes", "person")
        up = up_against(bot, door, shared_data, tmp_path, SPEC, *flags)
        vm = late = None
        try:
            rviz.endpoint_token("MS", "/cam0/detections_3d", DET3D_DDS, DET3D_HASH, "1:2:1,10:,:,:,,")
            rviz.endpoint_token("MS", "/cam0/tracks_3d", DET3D_DDS, DET3D_HASH, "1:2:1,10:,:,:,,")
            rviz.endpoint_token("MS", "/cam0/camera_info", INFO_DDS, INFO_HASH, "1:2:1,10:,:,:,,")
            dets = Received(
                rviz.session, f"0/cam0/detections_3d/{DET3D_DDS}/{DET3D_HASH}", "vision_msgs/msg/Detection3DArray"
            )
            tracks = Received(
                rviz.session, f"0/cam0/tracks_3d/{DET3D_DDS}/{DET3D_HASH}", "vision_msgs/msg/Detection3DArray"
            )
            infos = Received(rviz.session, f"0/cam0/camera_info/{INFO_DDS}/{INFO_HASH}", "sensor_msgs/msg/CameraInfo")
            wait_for(
                lambda: (
                    sum(len(msg.detections) for msg, _ in dets.items) >= 6
                    and any(msg.detections for msg, _ in tracks.items)
                    and infos.items
                ),
                90,
                step=0.2,
                what="Detection3DArray",
                procs=[up],
            )

            # Every 3D box is a person of the scene, in base_link, within 2 % of its range or 3 cm.
            truth = np.array(PEOPLE_BASE)
            cam_at = np.array(camera_pose(CAMERA).translation)
            located = [d for msg, _ in dets.items for d in msg.detections]
            for msg, att in dets.items:
                assert msg.header.frame_id == "base_link" and len(att) == 33
                assert (stamp_of(msg.header) - BASE_STAMP) % 200_000_000 == 0
            errors = []
            for d in located:
                p = d.bbox.center.position
                position = np.array([p.x, p.y, p.z])
                error = np.linalg.norm(truth - position, axis=1)
                nearest = int(error.argmin())
                allowed = max(0.02 * np.linalg.norm(truth[nearest] - cam_at), 0.03)
                errors.append((round(float(error[nearest]), 3), round(float(allowed), 3)))
                assert d.results[0].hypothesis.class_id == "person"
                assert d.results[0].pose.pose.position == d.bbox.center.position
                assert 0.3 < d.bbox.size.y < 2.5  # a person's height in metres, not pixels
            print("3D errors (m, allowed):", errors)
            assert all(e <= a for e, a in errors), errors
            tracked = [d for msg, _ in tracks.items for d in msg.detections]
            assert all(msg.header.frame_id == "base_link" for msg, _ in tracks.items)
            assert all(
                d.id.isdigit()
                and np.linalg.norm(
                    truth - [d.bbox.center.position.x, d.bbox.center.position.y, d.bbox.center.position.z], axis=1
                ).min()
                < 0.15
                for d in tracked
            )  # tracks smooth the positions: near a person, not exact
            info, _ = infos.items[-1]
            intr = camera.intrinsics
            assert (info.width, info.height, info.header.frame_id) == (intr.width, intr.height, "cam0_optical_frame")
            assert list(info.k) == [intr.fx, 0, intr.cx, 0, intr.fy, intr.cy, 0, 0, 1]
            assert list(info.d) == list(intr.d) and info.distortion_model == "plumb_bob"

            # /tf_static, transient local: a subscriber that joins now still gets the camera's pose,
            # from the publisher's cache, as rmw_zenoh's late-joining subscriptions do.
            vm = zenoh.open(client_config(door, "client"))
            stats = m.decode(
                next(r.ok for r in vm.get("vm/svc/bridge/ros2/stats", timeout=3) if r.ok).payload.to_bytes(), m.Status
            )
            assert stats.counters.get("tf_static_sent", 0) >= 1
            late = FakeNode(endpoint, "late_tf_listener")
            tf_key = f"0/tf_static/{TF_DDS}/{TF_HASH}"
            late.endpoint_token("MS", "/tf_static", TF_DDS, TF_HASH, "1:1:1,1:,:,:,,")
            received = []
            sub = zenoh.ext.declare_advanced_subscriber(
                late.session,
                tf_key,
                lambda s: received.append(s),
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
                recovery=zenoh.ext.RecoveryConfig(periodic_queries=None, heartbeat=True),
                subscriber_detection=True,
            )
            wait_for(lambda: received, 15, step=0.2, what="the cached /tf_static", procs=[up])
            msg = TS.deserialize_cdr(received[0].payload.to_bytes(), "tf2_msgs/msg/TFMessage")
            assert len(received[0].attachment.to_bytes()) == 33
            (tf,) = msg.transforms
            expected = camera_pose(CAMERA)  # scipy's quaternion for the same pose
            assert (tf.header.frame_id, tf.child_frame_id) == ("base_link", "cam0_optical_frame")
            t, q = tf.transform.translation, tf.transform.rotation
            assert np.allclose([t.x, t.y, t.z], expected.translation, atol=1e-6)
            assert np.allclose([q.x, q.y, q.z, q.w], expected.rotation, atol=1e-6)
            sub.undeclare()
            # An older querying subscriber (a plain get on the data key) is answered too.
            replies = [r.ok for r in late.session.get(tf_key, timeout=3) if r.ok]
            assert replies and replies[0].payload.to_bytes() == received[0].payload.to_bytes()

            tokens = [str(r.ok.key_expr) for r in rviz.session.liveliness().get("@ros2_lv/0/**", timeout=2) if r.ok]
            tf_token = [f.split("/") for f in tokens if "/%tf_static/" in f and "/MP/" in f]
            assert tf_token and tf_token[0][10:12] == [TF_DDS, TF_HASH] and tf_token[0][12].startswith("1:1:1,1:")
            assert any("/%cam0%detections_3d/" in f and "/MP/" in f for f in tokens)
        finally:
            up.stop(timeout=10)
            if late is not None:
                late.close()
            if vm is not None:
                vm.close()
    assert "Traceback" not in up.log(), up.log()[-4000:]
