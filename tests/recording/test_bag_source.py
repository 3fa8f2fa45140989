"""A ``ros2 bag`` folder (written here with rosbags' Writer, the stand-in for
``ros2 bag record -s mcap``) is a camera source: live, paced by its stamps, and lossless."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer

from shared import messages as m
from shared import rosmsg
from shared.procs import wait_for
from tests.recording.runs import VIDEO, lossless_up

FRAMES = 20
PERIOD_NS = 100_000_000  # 10 fps
BASE_NS = 1_700_000_000_123_456_789


def video_frames(shared_data, count: int, start: int = 300) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(shared_data / VIDEO))
    cap.set(cv2.CAP_PROP_POS_FRAMES, start)
    frames = [cap.read()[1] for _ in range(count)]
    cap.release()
    return frames


def write_bag(path, images: list[np.ndarray], plugin: StoragePlugin, compressed: bool) -> list[int]:
    """The bag, with one image message every 100 ms; returns the header stamps."""
    store = rosmsg.typestore("jazzy")
    typename = rosmsg.COMPRESSED_IMAGE if compressed else rosmsg.IMAGE
    stamps = [BASE_NS + i * PERIOD_NS for i in range(len(images))]
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conn = writer.add_connection(
            "/front/image_raw" + ("/compressed" if compressed else ""), typename, typestore=store
        )
        writer.add_connection("/front/other", "std_msgs/msg/String", typestore=store)
        for stamp, img in zip(stamps, images):
            hdr = rosmsg.header(stamp, "front")
            if compressed:
                msg = store.types[typename](
                    header=hdr, format="jpeg", data=np.frombuffer(cv2.imencode(".jpg", img)[1], np.uint8)
                )
            else:
                h, w = img.shape[:2]
                msg = store.types[typename](
                    header=hdr, height=h, width=w, encoding="bgr8", is_bigendian=0, step=w * 3, data=img.reshape(-1)
                )
            writer.write(conn, stamp + 5_000_000, bytes(rosmsg.serialize(msg, typename)))
    return stamps


@pytest.mark.parametrize(
    "plugin,compressed",
    [(StoragePlugin.MCAP, False), (StoragePlugin.SQLITE3, True)],
    ids=["mcap-image", "sqlite3-compressed"],
)
def test_bag_plays_live_paced_by_its_stamps(mesh, tmp_path, shared_data, plugin, compressed):
    images = video_frames(shared_data, FRAMES)
    stamps = write_bag(tmp_path / "bag", images, plugin, compressed)
    arrivals = []
    sub = mesh.session.declare_subscriber(
        "vm/cam0/frame",
        lambda s: arrivals.append((time.monotonic(), m.decode(s.payload.to_bytes(), m.Frame, str(s.encoding)))),
    )
    cam = mesh.start("camera", "camera", "--source", str(tmp_path / "bag"), "--no-loop")
    assert cam.wait(60) == 0, cam.log()
    wait_for(lambda: len(arrivals) >= len(stamps), 5)  # the last frames may still be on their way
    sub.undeclare()
    got = [f for _, f in arrivals]
    assert [f.stamp_ns for f in got] == stamps, "frames carry the recorded capture times"
    assert (got[0].width, got[0].height) == (images[0].shape[1], images[0].shape[0])
    if not compressed:
        assert np.array_equal(np.frombuffer(got[0].data, np.uint8).reshape(images[0].shape), images[0])
    spread = arrivals[-1][0] - arrivals[0][0]
    recorded = (stamps[-1] - stamps[0]) / 1e9
    print(f"{plugin.name}: {len(got)} frames over {spread:.2f} s, recorded over {recorded:.2f} s")
    assert spread >= 0.8 * recorded, "paced by the recorded stamps, not as fast as possible"


def test_bag_runs_lossless_through_the_pipeline(tmp_path, shared_data):
    stamps = write_bag(tmp_path / "bag", video_frames(shared_data, FRAMES), StoragePlugin.MCAP, False)
    run = lossless_up(tmp_path / "run", shared_data, str(tmp_path / "bag#/front/image_raw"))
    assert run.summary["frames_in"] == FRAMES
    assert [d.stamp_ns for d in run.detections] == stamps
    assert [t.stamp_ns for t in run.tracks] == stamps
    assert any(d.detections for d in run.detections), "the person in these frames is detected"
