"""``visionmesh ros2`` per variant: Humble keys with keyed attachments, a namespace with remapping,
and the ros2dds scheme (bare keys, no attachment). The ROS side is written here from the
documented format (../shared/ros2-notes.md) and decoded with rosbags; Detections come from the test."""

from __future__ import annotations

import struct
import time

import pytest
import xxhash
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from shared import messages as m
from shared.procs import wait_for
from tests.ros2.stand_in import DET_DDS, DET_HASH, VISION_MSGS
from tests.samples import bgr_frame, detections, person

TS = get_typestore(Stores.ROS2_HUMBLE)
TS.register({k: v for name, text in VISION_MSGS.items() for k, v in get_types_from_msg(text, name).items()})
VARIANTS = {
    "humble-keyed": (
        ["--distro", "humble", "--attachment", "keyed"],
        f"0/cam0/detections/{DET_DDS}/TypeHashNotSupported",
        "keyed",
    ),
    "jazzy-namespace-remap": (
        ["--namespace", "/robot1", "--remap", "/robot1/cam0/tracks:=/perception/tracks", "--domain", "5"],
        f"5/robot1/cam0/detections/{DET_DDS}/{DET_HASH}",
        "positional",
    ),
    "ros2dds": (["--scheme", "ros2dds"], "cam0/detections", None),
}


def _detections(seq: int) -> m.Detections:
    stamp = 1_700_000_000_000_000_000 + seq
    return detections([person([1, 2, 11, 22], 0.5)], seq=seq, stamp_ns=stamp, model="x", instance="t")


def _tokens(mesh, domain: int) -> list[str]:
    replies = mesh.session.liveliness().get(f"@ros2_lv/{domain}/**", timeout=1)
    return [str(r.ok.key_expr) for r in replies if r.ok]


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_bridge_variant(mesh, variant):
    flags, key, form = VARIANTS[variant]
    got = []
    sub = mesh.session.declare_subscriber(
        key,
        lambda s: got.append(
            (
                TS.deserialize_cdr(s.payload.to_bytes(), "vision_msgs/msg/Detection2DArray"),
                s.attachment.to_bytes() if s.attachment is not None else None,
            )
        ),
    )
    bridge = mesh.start("ros2", "ros2", "--cameras", "cam0", "--instance", "ros2", *flags)
    mesh.wait_ready("bridge", "ros2", proc=bridge)
    seq = 0
    deadline = time.monotonic() + 20
    while len(got) < 3 and time.monotonic() < deadline:
        seq += 1
        mesh.session.put("vm/cam0/detections", m.encode(_detections(seq)), encoding=m.Detections.wire_encoding())
        time.sleep(0.1)
    sub.undeclare()
    assert len(got) >= 3, bridge.log()
    msg, _ = got[0]
    assert msg.detections[0].bbox.center.position.x == 6 and msg.detections[0].bbox.size_y == 20
    domain = 5 if "namespace" in variant else 0
    tokens = _tokens(mesh, domain)
    if form is None:
        assert all(a is None for _, a in got) and not tokens
        return
    (det_token,) = [t for t in tokens if "/MP/" in t and "%cam0%detections/" in t]
    gid = xxhash.xxh3_128_intdigest(det_token.encode()).to_bytes(16, "little")
    seqs = []
    for _, a in got:
        if form == "positional":
            assert len(a) == 33 and a[16] == 16 and a[17:] == gid
            seqs.append(struct.unpack_from("<q", a)[0])
        else:
            assert a[:16] == b"\x0fsequence_number" and a[24:41] == b"\x10source_timestamp"
            assert a[49:60] == b"\x0asource_gid" and a[60] == 16 and a[61:] == gid and len(a) == 77
            seqs.append(struct.unpack_from("<q", a, 16)[0])
    assert seqs == list(range(1, len(seqs) + 1))
    if variant == "humble-keyed":
        assert det_token.split("/")[11] == "TypeHashNotSupported"
    else:
        fields = det_token.split("/")
        assert fields[7] == "%robot1" and fields[8] == "visionmesh"
        assert any("/%perception%tracks/" in t for t in tokens), tokens


def test_images_only_while_subscribed_raw_and_compressed(mesh):
    """No frame is even subscribed to until a ROS subscriber appears; a raw frame reaches both
    /image_raw (as it is) and /image_raw/compressed (JPEG-encoded for that subscriber)."""
    import cv2
    import numpy as np

    from tests.ros2.stand_in import IMAGE_HASH

    bridge = mesh.start("ros2", "ros2", "--cameras", "cam0", "--instance", "ros2")
    mesh.wait_ready("bridge", "ros2", proc=bridge)
    yy, xx = np.mgrid[0:48, 0:64]
    pixels = np.dstack([xx * 4, yy * 5, (xx + yy) * 2]).astype(np.uint8)  # smooth: JPEG keeps it close
    frame = bgr_frame(pixels, seq=1, stamp_ns=1_700_000_000_123_456_789)
    frames = mesh.session.declare_publisher("vm/cam0/frame", encoding=m.Frame.wire_encoding())
    frames.put(m.encode(frame))
    # The bridge's answer comes after the router has told our session of every subscriber it knows
    # (the same link, in order): none may be on the frames yet.
    assert mesh.stats("bridge", "ros2").counters.get("images_sent", 0) == 0
    assert not frames.matching_status.matching, "the bridge subscribed to frames with no ROS subscriber"
    comp_hash = "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a"
    raw, comp = [], []
    subs = [
        mesh.session.declare_subscriber(
            f"0/cam0/image_raw/sensor_msgs::msg::dds_::Image_/{IMAGE_HASH}", lambda s: raw.append(s.payload.to_bytes())
        ),
        mesh.session.declare_subscriber(
            f"0/cam0/image_raw/compressed/sensor_msgs::msg::dds_::CompressedImage_/{comp_hash}",
            lambda s: comp.append(s.payload.to_bytes()),
        ),
    ]
    deadline = time.monotonic() + 15
    while (not raw or not comp) and time.monotonic() < deadline:
        frames.put(m.encode(frame))
        time.sleep(0.1)
    subscribed = wait_for(lambda: frames.matching_status.matching, 5)  # the check above could see one
    for sub in subs:
        sub.undeclare()
    assert raw and comp, bridge.log()
    assert subscribed, "matching never showed the bridge's subscriber to the frames"
    image = TS.deserialize_cdr(raw[0], "sensor_msgs/msg/Image")
    assert image.encoding == "bgr8" and np.array_equal(image.data.reshape(48, 64, 3), pixels)
    assert image.header.stamp.sec == 1_700_000_000 and image.header.stamp.nanosec == 123_456_789
    jpeg = TS.deserialize_cdr(comp[0], "sensor_msgs/msg/CompressedImage")
    decoded = cv2.imdecode(np.asarray(jpeg.data), cv2.IMREAD_COLOR)
    assert jpeg.format == "jpeg" and decoded.shape == (48, 64, 3)
    assert np.abs(decoded.astype(int) - pixels).mean() < 3
