"""``visionmesh ros2`` advertises a camera's 3D topics only once depth appears: a camera with no
depth (Detections only) shows ``detections``, ``tracks``, ``annotations`` and the image topics in
the ROS graph, never ``camera_info``, ``detections_3d``, ``tracks_3d`` or ``/tf_static``; its first
CameraInfo (what a camera with depth sends) brings them, and ``/tf_static``'s transform names the
camera's one frame id (services/ros2/frames.py) whatever the CameraInfo calls it."""

from __future__ import annotations

import zenoh

from shared import messages as m
from shared.procs import wait_for
from tests.samples import detections, person

SPATIAL = ("%cam0%camera_info", "%cam0%detections_3d", "%cam0%tracks_3d", "%tf_static")
PLAIN = ("%cam0%detections", "%cam0%tracks", "%cam0%annotations", "%cam0%image_raw")
STAMP = 1_700_000_000_000_000_000


def topics(mesh) -> set[str]:
    """The topic field of every publisher token in domain 0 (``ros2 topic list``'s source)."""
    out = set()
    for reply in mesh.session.liveliness().get("@ros2_lv/0/**", timeout=1):
        if reply.ok:
            fields = str(reply.ok.key_expr).split("/")
            if len(fields) > 10 and fields[5] == "MP":
                out.add(fields[9])
    return out


def camera_info() -> m.CameraInfo:
    return m.CameraInfo(
        camera_id="cam0",
        stamp_ns=STAMP,
        width=640,
        height=480,
        fx=525.0,
        fy=525.0,
        cx=319.5,
        cy=239.5,
        frame_id="camA_optical_frame",
        base_frame_id="base_link",
        base_from_optical=[0.1, 0.0, 1.2, -0.5, 0.5, -0.5, 0.5],
    )


def test_3d_topics_appear_with_depth_and_not_before(mesh):
    bridge = mesh.start("ros2", "ros2", "--instance", "ros2")
    mesh.wait_ready("bridge", "ros2", proc=bridge)
    pub = mesh.session.declare_publisher("vm/cam0/detections", encoding=zenoh.Encoding(m.Detections.wire_encoding()))
    dets = detections([person([1, 2, 11, 22], 0.5)], stamp_ns=STAMP, model="x", instance="t")
    pub.put(m.encode(dets))
    assert wait_for(lambda: all(t in topics(mesh) for t in PLAIN), 20, what="the camera's 2D topics")
    assert not any(t in topics(mesh) for t in SPATIAL), topics(mesh)

    tf = []
    tf_sub = mesh.session.declare_subscriber("0/tf_static/**", lambda s: tf.append(s.payload.to_bytes()))
    info_pub = mesh.session.declare_publisher(
        "vm/cam0/camera_info", encoding=zenoh.Encoding(m.CameraInfo.wire_encoding())
    )
    info_pub.put(m.encode(camera_info()))
    assert wait_for(lambda: all(t in topics(mesh) for t in SPATIAL), 20, what="the 3D topics, with depth")
    wait_for(lambda: tf, 10, what="/tf_static")
    tf_sub.undeclare()
    from shared import rosmsg

    msg = rosmsg.deserialize(tf[0], rosmsg.TF_MESSAGE)
    (transform,) = msg.transforms
    assert (transform.header.frame_id, transform.child_frame_id) == ("base_link", "cam0_optical_frame")
