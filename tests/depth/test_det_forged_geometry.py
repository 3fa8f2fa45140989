"""Forged but well-formed 3D input against a real detector process (real model, real Zenoh):
a CameraInfo whose focal length is 1e-320 is rejected at the detector's boundary and counted,
and every Detections it publishes stays finite; depth for 1,000 invented cameras costs a
bounded amount of memory, each eviction counted."""

from __future__ import annotations

import math
import queue
from pathlib import Path

import msgspec
import numpy as np
import zenoh

from services.detector.localize import MAX_DEPTH_CAMERAS
from shared import messages as m
from shared.procs import wait_for
from tests.depth.scene import CAMERA_INFO, camera_pose, scene

STAMP = 1_700_000_000_000_000_000
PERIOD = 100_000_000
INVENTED = 1000
GROWTH_LIMIT_MB = 50  # the issue's bound; unbounded, 1,000 cameras' depth is ~150 MB here


def _put(session, key: str, msg, seq: int = 0, stamp: int = STAMP) -> None:
    session.put(
        key,
        m.encode(msg),
        encoding=type(msg).wire_encoding(),
        attachment=m.encode_header(m.FrameHeader(seq, stamp, "", "s1")),
        congestion_control=zenoh.CongestionControl.BLOCK,
    )


def _info(camera: str, **override) -> m.CameraInfo:
    pose = camera_pose("camA")
    fields = {**CAMERA_INFO, **override}
    return m.CameraInfo(
        camera_id=camera,
        stamp_ns=STAMP,
        frame_id=f"{camera}_optical_frame",
        base_frame_id="base_link",
        base_from_optical=pose.as_list(),
        **fields,
    )


def _depth(camera: str, depth: np.ndarray, seq: int, stamp: int) -> m.DepthFrame:
    return m.DepthFrame(
        camera_id=camera,
        seq=seq,
        stamp_ns=stamp,
        stream="s1",
        width=depth.shape[1],
        height=depth.shape[0],
        encoding="16UC1",
        data=np.ascontiguousarray(depth).data.cast("B"),
    )


def _frame(camera: str, image: np.ndarray, seq: int, stamp: int) -> m.Frame:
    return m.Frame(
        camera_id=camera,
        seq=seq,
        stamp_ns=stamp,
        width=image.shape[1],
        height=image.shape[0],
        encoding="bgr8",
        data=np.ascontiguousarray(image).data.cast("B"),
        stream="s1",
    )


def _counters(mesh, instance: str) -> dict:
    return mesh.stats("detector", instance).counters


def test_forged_camera_info_is_rejected_and_positions_stay_finite(mesh, shared_data: Path, yolox_model: Path):
    det = mesh.start(
        "detector", "detector", "--model", str(yolox_model), "--instance", "geo-det", "--threads", "1"
    )  # fmt: skip
    mesh.wait_ready("detector", "geo-det", timeout=60, proc=det)
    image, depth, truth = scene(shared_data / "images", "camA").render(0.0)
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    sub = mesh.session.declare_subscriber("vm/camA/detections", lambda s: inbox.put(s.payload.to_bytes()))
    seq = 0

    def one_frame(info: m.CameraInfo) -> dict | None:
        """Send camera_info, depth and the frame; the raw Detections of that frame, if any."""
        nonlocal seq
        seq += 1
        stamp = STAMP + seq * PERIOD
        _put(mesh.session, "vm/camA/camera_info", info)
        _put(mesh.session, "vm/camA/depth", _depth("camA", depth, seq, stamp), seq, stamp)
        _put(mesh.session, "vm/camA/frame", _frame("camA", image, seq, stamp), seq, stamp)
        try:
            while True:  # raw msgpack: an inf would show here, before any validation
                msg = msgspec.msgpack.decode(inbox.get(timeout=5))
                if msg["seq"] == seq:
                    return msg
        except queue.Empty:
            return None

    def positions(msg: dict | None) -> list:
        return [d["position_m"] for d in (msg or {}).get("detections", []) if d.get("position_m") is not None]

    try:
        forged = _info("camA", fx=1e-320)
        seen = [one_frame(forged) for _ in range(4)]
        got = [msg for msg in seen if msg is not None and msg["detections"]]
        assert got, "the detector stopped producing Detections"
        assert not any(positions(msg) for msg in got), "3D from a forged CameraInfo"
        c = wait_for(lambda: (c := _counters(mesh, "geo-det")).get("rejected.zenoh.camera_info") and c, 10)
        assert c and c["rejected.zenoh.camera_info"] >= 1, c

        # A good CameraInfo gives 3D at once; a forged one after it changes nothing.
        good = _info("camA")
        placed = wait_for(lambda: positions(one_frame(good)), 20, what="3D from the good CameraInfo")
        after = [positions(one_frame(info)) for info in (forged, _info("camA", fy=float("inf")), forged)]
        for p in [placed, *after]:
            assert p and all(math.isfinite(v) for xyz in p for v in xyz), p
        truth_base = [t.position_base for t in truth]
        assert min(np.linalg.norm(np.array(placed[0]) - t) for t in truth_base) < 0.25
        assert det.alive()
    finally:
        sub.undeclare()


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def test_depth_of_a_thousand_invented_cameras_is_bounded_and_counted(mesh, yolox_model: Path):
    det = mesh.start(
        "detector", "detector", "--model", str(yolox_model), "--instance", "flood-det", "--threads", "1"
    )  # fmt: skip
    mesh.wait_ready("detector", "flood-det", timeout=60, proc=det)
    depth = np.full((240, 320), 1500, np.uint16)  # 150 kB each
    warm = 2 * MAX_DEPTH_CAMERAS

    def evicted() -> int:
        return _counters(mesh, "flood-det").get("evicted.depth_cameras", 0)

    # Fill the bound first, so what is measured is what 1,000 more cameras add.
    for i in range(warm):
        _put(mesh.session, f"vm/warm{i}/depth", _depth(f"warm{i}", depth, 0, STAMP))
    wait_for(lambda: evicted() == warm - MAX_DEPTH_CAMERAS, 30, what="the warm-up's evictions")
    before = _rss_mb(det.pid)
    for i in range(INVENTED):
        _put(mesh.session, f"vm/fake{i:04d}/depth", _depth(f"fake{i:04d}", depth, 0, STAMP))
    wait_for(lambda: evicted() >= warm - MAX_DEPTH_CAMERAS + INVENTED, 60, what="an eviction per invented camera")
    growth = _rss_mb(det.pid) - before
    print(f"detector RSS +{growth:.1f} MB for {INVENTED} invented cameras; evicted {evicted()}")
    assert evicted() == warm - MAX_DEPTH_CAMERAS + INVENTED
    assert growth < GROWTH_LIMIT_MB, growth
    assert det.alive()
