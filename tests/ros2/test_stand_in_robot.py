"""The pipeline against a stand-in ROS 2 robot, with no ROS installed.

The robot (tests/ros2/stand_in.py) is written from rmw_zenoh's documented wire format (ros2-notes,
rmw_zenoh docs/design.md), NOT from the bridge's helpers: a router configured like rmw_zenohd,
a camera node publishing rosbags-encoded Images of the demo video's frames with 33-byte
attachments, and a subscriber node that decodes what the bridge sends with rosbags. Then
``visionmesh up --source ros2:/cam/image_raw --ros2 tcp/...`` runs the real pipeline against it.
"""

from __future__ import annotations

import struct
import time

import numpy as np
import xxhash
import zenoh

from shared import messages as m
from shared.procs import wait_for
from tests.harness import client_config, free_port
from tests.ros2.robot_run import boxes2d, robot, subscribes_to_the_camera, up_against
from tests.ros2.stand_in import (
    BASE_STAMP,
    DET_DDS,
    DET_HASH,
    IMAGE_DDS,
    IMAGE_HASH,
    PERIOD_NS,
    FakeCamera,
    Received,
    register_vision_msgs,
    stamp_of,
    video_frames,
)


def test_pipeline_against_a_stand_in_robot(shared_data, tmp_path):
    register_vision_msgs()
    door = f"tcp/127.0.0.1:{free_port()}"
    frames = video_frames(shared_data)
    with robot("fake_camera", lambda node: FakeCamera(node, frames), "planner") as bot:
        planner, camera = bot.nodes["planner"], bot.camera
        up = up_against(bot, door, shared_data, tmp_path, "ros2:/cam/image_raw")
        vm = None
        try:
            det_key = f"0/cam0/detections/{DET_DDS}/{DET_HASH}"
            planner.endpoint_token("MS", "/cam0/detections", DET_DDS, DET_HASH, "1:2:1,10:,:,:,,")
            planner.endpoint_token("MS", "/cam0/tracks", DET_DDS, DET_HASH, "1:2:1,10:,:,:,,")
            dets = Received(planner.session, det_key, "vision_msgs/msg/Detection2DArray")
            tracks = Received(
                planner.session, f"0/cam0/tracks/{DET_DDS}/{DET_HASH}", "vision_msgs/msg/Detection2DArray"
            )
            # A Humble node on our topic: the bridge must warn about (and count) the hash mismatch.
            planner.endpoint_token("MS", "/cam0/detections", DET_DDS, "TypeHashNotSupported", "1:2:1,10:,:,:,,")

            wait_for(
                lambda: len(dets.items) >= 8 and len(tracks.items) >= 3,
                90,
                step=0.2,
                what="Detection2DArray on ROS",
                procs=[up],
            )
            vm = zenoh.open(client_config(door, "client"))
            bridge_stats = m.decode(
                next(r.ok for r in vm.get("vm/svc/bridge/ros2/stats", timeout=3) if r.ok).payload.to_bytes(), m.Status
            )
            assert bridge_stats.counters.get("images_sent", 0) == 0  # nobody watches the images yet
            assert bridge_stats.counters.get("type_hash_conflicts", 0) >= 1

            # Boxes and track ids as the pipeline's own Detections and Tracks of the same frame (same stamp).
            ours: dict[tuple[str, int], object] = {}

            def on_ours(sample):
                kind = m.Detections if str(sample.key_expr).endswith("detections") else m.Tracks
                msg = m.decode(sample.payload.to_bytes(), kind)
                ours.setdefault((kind.__name__, msg.stamp_ns), msg)

            vm_subs = [vm.declare_subscriber(f"vm/cam0/{k}", on_ours) for k in ("detections", "tracks")]
            first_det, first_trk = len(dets.items), len(tracks.items)

            def pairs(received, first, kind):
                return [
                    (msg, ours[(kind, stamp_of(msg.header))])
                    for msg, _ in received.items[first:]
                    if (kind, stamp_of(msg.header)) in ours
                ]

            wait_for(
                lambda: pairs(dets, first_det, "Detections") and pairs(tracks, first_trk, "Tracks"),
                30,
                step=0.2,
                what="Detections and Tracks with their Detection2DArray",
                procs=[up],
            )
            for sub in vm_subs:
                sub.undeclare()

            def expected(objects, ids):
                return [
                    ((b[0] + b[2]) / 2, (b[1] + b[3]) / 2, b[2] - b[0], b[3] - b[1], x.label, x.score, i)
                    for x, i in zip(objects, ids)
                    for b in [x.box]
                ]

            for msg, det in pairs(dets, first_det, "Detections"):
                assert msg.header.frame_id == "cam0_optical_frame"
                assert boxes2d(msg) == expected(det.detections, [""] * len(det.detections))  # same float64: exact
            for msg, trk in pairs(tracks, first_trk, "Tracks"):
                assert msg.header.frame_id == "cam0_optical_frame"
                assert boxes2d(msg) == expected(trk.tracks, [str(t.track_id) for t in trk.tracks])
            stamps = [stamp_of(msg.header) for msg, _ in dets.items]
            assert all(
                (s - BASE_STAMP) % PERIOD_NS == 0 and 0 <= s - BASE_STAMP < camera.sent * PERIOD_NS for s in stamps
            ), stamps[:5]
            assert sum(len(msg.detections) for msg, _ in dets.items) > 0
            labels = {d.results[0].hypothesis.class_id for msg, _ in dets.items for d in msg.detections}
            assert "person" in labels
            assert all(d.id.isdigit() for msg, _ in tracks.items for d in msg.detections)
            assert any(msg.detections for msg, _ in tracks.items)

            # The ROS graph: the bridge's node and publishers, the camera source's subscriber.
            replies = planner.session.liveliness().get("@ros2_lv/0/**", timeout=2)
            tokens = [str(r.ok.key_expr) for r in replies if r.ok]
            fields = [t.split("/") for t in tokens]
            nodes = {f[8] for f in fields if len(f) == 9 and f[5] == "NN"}
            assert {"visionmesh", "visionmesh_camera", "planner", "fake_camera"} <= nodes, tokens
            pubs = {
                f[9]: (t, f) for t, f in zip(tokens, fields) if len(f) == 13 and f[5] == "MP" and f[8] == "visionmesh"
            }
            assert {
                "%cam0%detections",
                "%cam0%tracks",
                "%cam0%annotations",
                "%cam0%image_raw",
                "%cam0%image_raw%compressed",
            } <= set(pubs), tokens
            for _, f in pubs.values():
                assert f[1] == "0" and f[6] == "%" and f[7] == "%" and all(f)
                assert f[11].startswith("RIHS01_") and len(f[11]) == 71
                assert len(f[12].split(":")) == 6
            assert pubs["%cam0%detections"][1][10:12] == [DET_DDS, DET_HASH]
            assert subscribes_to_the_camera(fields), tokens

            # Attachments: 33 bytes, sequence 1, 2, 3... , GID = XXH3-128 of the publisher's token.
            det_token = pubs["%cam0%detections"][0]
            gid = xxhash.xxh3_128_intdigest(det_token.encode()).to_bytes(16, "little")
            seqs = []
            for _, att in dets.items:
                assert len(att) == 33 and att[16] == 16 and att[17:] == gid
                seq, source_ns = struct.unpack_from("<qq", att)
                assert abs(source_ns - time.time_ns()) < 300e9
                seqs.append(seq)
            assert seqs == list(range(1, len(seqs) + 1))

            # Images: none until a ROS subscriber appears; then the frames we published, unchanged.
            planner.endpoint_token("MS", "/cam0/image_raw", IMAGE_DDS, IMAGE_HASH, "2:2:1,5:,:,:,,")
            images = Received(planner.session, f"0/cam0/image_raw/{IMAGE_DDS}/{IMAGE_HASH}", "sensor_msgs/msg/Image")
            wait_for(lambda: len(images.items) >= 2, 30, step=0.2, what="an Image from the bridge", procs=[up])
            img, att = images.items[-1]
            assert (img.encoding, img.width, img.height) == ("bgr8", 768, 432) and len(att) == 33
            pixels = np.asarray(img.data).reshape(432, 768, 3)
            assert np.array_equal(pixels, camera.frame_at(stamp_of(img.header)))
        finally:
            up.stop(timeout=10)
            if vm is not None:
                vm.close()
    assert "Traceback" not in up.log(), up.log()[-4000:]
