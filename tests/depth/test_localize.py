"""The detector's 3D hook over a real Zenoh session: depth and camera_info go out as the camera
sends them, ``fill`` puts positions on the detections, and every kind of bad depth leaves the
detections without 3D, counted by its reason."""

from __future__ import annotations

import numpy as np
import pytest
import zenoh

from services.detector.localize import DepthLocalizer
from shared import messages as m
from shared.procs import free_port, wait_for
from shared.service import Service
from shared.settings import CommonSettings, UsageError
from shared.zsession import closed_config
from tests.depth.scene import CAMERA_INFO, camera_pose, extrinsics_text, scene
from tests.samples import detections, person

STAMP = 1_700_000_000_000_000_000
PERIOD = 100_000_000


@pytest.fixture
def bus():
    session = zenoh.open(closed_config(listen=[f"tcp/127.0.0.1:{free_port()}"]))
    svc = Service(session, "detector", CommonSettings(instance="test-localize"))
    try:
        yield session, svc
    finally:
        svc.close()
        session.close()


def _send_info(session, camera: str, transform=None) -> None:
    info = m.CameraInfo(
        camera_id=camera,
        stamp_ns=STAMP,
        frame_id=f"{camera}_optical_frame",
        base_frame_id=transform.parent_frame if transform else "",
        base_from_optical=transform.as_list() if transform else [],
        **{k: v for k, v in CAMERA_INFO.items()},
    )
    session.put(f"vm/{camera}/camera_info", m.encode(info), encoding=m.CameraInfo.wire_encoding())


def _send_depth(session, camera: str, stamp: int, depth: np.ndarray) -> None:
    enc = "16UC1" if depth.dtype == np.uint16 else "32FC1"
    msg = m.DepthFrame(
        camera_id=camera,
        seq=0,
        stamp_ns=stamp,
        width=depth.shape[1],
        height=depth.shape[0],
        encoding=enc,
        data=memoryview(np.ascontiguousarray(depth)).cast("B"),
    )
    session.put(
        f"vm/{camera}/depth",
        m.encode(msg),
        encoding=m.DepthFrame.wire_encoding(),
        attachment=m.encode_header(m.FrameHeader(0, stamp, "", "")),
    )


def _detections(camera: str, stamp: int, boxes) -> m.Detections:
    return detections([person(b, 0.9) for b in boxes], camera, stamp_ns=stamp, model="t", instance="t")


def _wait(condition, timeout=5.0):
    wait_for(condition, timeout, step=0.01, what="the localizer to take it in")


@pytest.mark.parametrize("extrinsics_from", ["camera_info", "detector"])
def test_positions_through_the_bus_within_2_percent_or_3_cm(bus, shared_data, extrinsics_from):
    session, svc = bus
    pose = camera_pose("camA")
    flags = [f"camA={extrinsics_text('camA')}"] if extrinsics_from == "detector" else []
    loc = DepthLocalizer(session, svc, flags, "base_link")
    try:
        _, depth, truth = scene(shared_data / "images", "camA").render(0.0)
        _send_info(session, "camA", pose if extrinsics_from == "camera_info" else None)
        for i in range(3):  # the frames before and after it, as a live camera sends them
            _send_depth(session, "camA", STAMP + (i - 1) * PERIOD, depth if i == 1 else np.zeros_like(depth))
        _wait(lambda: "camA" in loc.infos and len(loc.pairers.get("camA", ())) == 3)
        msg = _detections("camA", STAMP + 4_000_000, [t.box for t in truth])
        loc.fill(msg)
        for det, t in zip(msg.detections, truth):
            error = np.linalg.norm(np.array(det.position_m) - t.position_base)
            assert error <= max(0.02 * t.position_optical[2], 0.03)
            assert det.position_frame == "base_link" and det.depth_confidence > 0.5
            assert det.size_m == pytest.approx(t.size_m, rel=0.05)
        decoded = m.decode(m.encode(msg), m.Detections)  # the wire carries it, validated
        assert decoded.detections[0].position_m == msg.detections[0].position_m
        assert svc.counters["depth_paired"] == 1
    finally:
        loc.close()


def test_bad_depth_gives_no_3d_and_counts_the_reason(bus):
    session, svc = bus
    loc = DepthLocalizer(session, svc, tolerance_ms=50)
    try:
        boxes = [[100, 100, 200, 300]]
        plain = _detections("camZ", STAMP, boxes)
        loc.fill(plain)  # a camera that never sent depth or camera_info: left alone, nothing counted
        assert plain.detections[0].position_m is None and "depth_missing" not in svc.counters

        _send_info(session, "camA")
        _wait(lambda: "camA" in loc.infos)
        cases = [
            ("missing", None, None),
            ("misaligned", STAMP + 10 * PERIOD, np.full((480, 640), 2000, np.uint16)),
            ("all_zeros", STAMP + 20 * PERIOD, np.zeros((480, 640), np.uint16)),
            ("wrong_size", STAMP + 30 * PERIOD, np.full((240, 320), 2000, np.uint16)),
            ("all_zeros", STAMP + 40 * PERIOD, np.full((480, 640), np.nan, np.float32)),
        ]
        for reason, stamp, depth in cases:
            colour_stamp = stamp + 2 * PERIOD if reason == "misaligned" else (stamp or STAMP)
            if depth is not None:
                held = len(loc.pairers.get("camA", ()))
                _send_depth(session, "camA", stamp, depth)
                _wait(lambda held=held: len(loc.pairers.get("camA", ())) > held)
            msg = _detections("camA", colour_stamp, boxes)
            before = svc.counters.get(f"depth_{reason}", 0)
            loc.fill(msg)
            assert msg.detections[0].position_m is None, reason
            assert svc.counters[f"depth_{reason}"] == before + 1, reason
        # Depth but no camera_info: no 3D, counted too.
        _send_depth(session, "camY", STAMP, np.full((480, 640), 2000, np.uint16))
        _wait(lambda: "camY" in loc.pairers)
        msg = _detections("camY", STAMP, boxes)
        loc.fill(msg)
        assert msg.detections[0].position_m is None and svc.counters["depth_no_camera_info"] >= 1
    finally:
        loc.close()


def test_bad_extrinsics_flag_is_a_usage_error(bus):
    session, svc = bus
    with pytest.raises(UsageError, match="extrinsics"):
        DepthLocalizer(session, svc, ["camA=1 2 3"])
