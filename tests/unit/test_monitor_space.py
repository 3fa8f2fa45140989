"""services/monitor/space.py: a camera's pose from its CameraInfo, track ranges and trails,
checked against scipy's Rotation and plain vector arithmetic."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from services.monitor.annotate import track_label
from services.monitor.space import TRAIL_POINTS, CameraPose, CameraSpace
from shared import messages as m
from tests import samples


def info(base_from_optical=(), base="", frame="cam0_optical_frame") -> m.CameraInfo:
    return m.CameraInfo(
        camera_id="cam0",
        stamp_ns=1,
        width=640,
        height=480,
        fx=320.0,
        fy=320.0,
        cx=319.5,
        cy=239.5,
        frame_id=frame,
        base_frame_id=base,
        base_from_optical=list(base_from_optical),
    )


def track(track_id, position, frame="base_link", object_id=-1) -> m.Track:
    return samples.track(
        track_id, [0, 0, 10, 10], 0.91, position_m=list(position), position_frame=frame, object_id=object_id
    )


def test_pose_axis_is_the_optical_z_axis_in_the_base_frame():
    rot = Rotation.from_euler("z", 30, degrees=True) * Rotation.from_matrix([[0, 0, 1], [-1, 0, 0], [0, -1, 0]])
    t = np.array([0.4, -0.9, 1.2])
    pose = CameraPose.of(info([*t, *rot.as_quat()], "base_link"))
    snap = pose.snapshot()
    assert snap["base_frame_id"] == "base_link" and snap["frame_id"] == "cam0_optical_frame"
    np.testing.assert_allclose(snap["axis"], rot.apply([0, 0, 1]), atol=1e-6)
    np.testing.assert_allclose(snap["axis"], [np.cos(np.pi / 6), np.sin(np.pi / 6), 0], atol=1e-6)
    np.testing.assert_allclose(snap["position_m"], t)
    assert abs(snap["hfov_deg"] - 90.0) < 0.01  # 640 px wide at fx = 320
    p = rot.apply([0.5, -0.2, 4.0]) + t  # a point 4 m ahead of the camera, a little off its axis
    assert abs(pose.range_m(p, "base_link") - np.linalg.norm([0.5, -0.2, 4.0])) < 1e-9
    assert pose.range_m(p, "map") is None  # a frame it cannot place


def test_without_extrinsics_ranges_are_in_the_optical_frame():
    pose = CameraPose.of(info())
    assert pose.snapshot()["position_m"] is None and pose.snapshot()["axis"] is None
    assert pose.range_m([3.0, 0.0, 4.0], "cam0_optical_frame") == 5.0


def test_space_keeps_positioned_tracks_short_trails_and_ranges():
    space = CameraSpace()
    assert space.snapshot() == {"pose": None, "tracks_3d": []}
    unplaced = samples.track(9, [0, 0, 5, 5], 0.5, label="cup", class_id=41, age_s=0.1, hits=1)
    for i in range(TRAIL_POINTS + 5):
        space.on_tracks([track(3, (3.0 + 0.1 * i, 0.0, 0.85), object_id=7), unplaced])
    snap = space.snapshot()
    assert [t["track_id"] for t in snap["tracks_3d"]] == [3]
    entry = snap["tracks_3d"][0]
    assert entry["distance_m"] is None  # no pose yet: the range is not known
    assert len(entry["trail_m"]) == TRAIL_POINTS and entry["trail_m"][-1] == entry["position_m"]
    assert entry["object_id"] == 7 and entry["position_frame"] == "base_link"
    space.on_camera_info(info([0, 0, 0.85, *Rotation.identity().as_quat()], "base_link"))
    assert abs(space.snapshot()["tracks_3d"][0]["distance_m"] - entry["position_m"][0]) < 1e-3
    space.on_tracks([track(4, (1.0, 1.0, 0.85))])
    assert list(space.trails) == [4]  # track 3's trail went with it
    assert track_label(track(4, (0, 0, 0)), space.distances()[4]) == "person #4 0.91 1.4 m"
