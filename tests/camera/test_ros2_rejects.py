"""#26: malformed and extreme ROS 2 CDR on the camera's input topic, through real processes (the
stand-in robot of tests/ros2/stand_in.py and a real ``visionmesh camera --source ros2:...``).

Each payload is refused at the source's boundary, counted as ``rejected.ros2.<reason>`` in the
camera's Status (the reason it was built to have), and the camera publishes the next valid image;
it never exits, and its memory grows by less than 50 MB over the whole run."""

from __future__ import annotations

import collections
import time

import psutil

from shared import messages as m
from shared.procs import wait_for
from tests.camera.cdr_cases import extreme, malformed, tiny
from tests.ros2.robot_run import robot
from tests.ros2.stand_in import BASE_STAMP, PayloadCamera, image_payload

MAX_GROWTH_MB = 50.0


def decode_frame(raw: bytes) -> m.Frame:
    return m.decode(raw, m.Frame)


def rejected(status: m.Status) -> dict[str, int]:
    return {k: v for k, v in status.counters.items() if k.startswith("rejected.ros2.")}


def test_malformed_and_extreme_cdr_are_counted_and_the_camera_keeps_publishing(mesh):
    frames: collections.deque = collections.deque()
    with robot("fake_camera", PayloadCamera) as bot:
        cam = mesh.start("camera", "camera", "--source", f"ros2:/cam/image_raw?endpoint={bot.endpoint}")
        mesh.wait_ready("camera", "cam0", proc=cam)
        sub = mesh.session.declare_subscriber("vm/cam0/frame", lambda s: frames.append(s.payload.to_bytes()))
        good = tiny(32, 24)
        stamp = BASE_STAMP

        def send_good():
            """A valid image, sent until the camera publishes it (again every 2 s: at the start
            the routes through the robot's router may not be there yet)."""
            nonlocal stamp
            stamp += 1_000_000
            payload = image_payload(good, stamp)
            sent_at = [0.0]

            def published():
                if time.monotonic() - sent_at[0] > 2.0:
                    bot.camera.send(payload)
                    sent_at[0] = time.monotonic()
                return next((f for f in map(decode_frame, list(frames)) if f.stamp_ns == stamp), None)

            frame = wait_for(published, 30, step=0.02, procs=[cam], what="a valid image published")
            assert (frame.width, frame.height) == (32, 24)

        send_good()
        rss_before = psutil.Process(cam.pid).memory_info().rss
        expected: collections.Counter = collections.Counter()
        back_after: list[float] = []  # printed, not asserted: a loaded machine decides it
        for name, payload, reason in malformed() + extreme():
            if reason is None:
                continue
            bot.camera.send(payload)
            expected[f"rejected.ros2.{reason}"] += 1
            counted = wait_for(lambda: rejected(mesh.stats("camera", "cam0")) == expected, 20, step=0.05, procs=[cam])
            assert counted, f"{name}: not counted as {reason}: {rejected(mesh.stats('camera', 'cam0'))}"
            started = time.monotonic()
            send_good()  # it goes on at once with the next valid image
            back_after.append(time.monotonic() - started)
        print(f"after a rejection, the next image was out within {max(back_after):.3f} s (the issue's bar: 1 s)")
        growth_mb = (psutil.Process(cam.pid).memory_info().rss - rss_before) / 2**20
        sub.undeclare()
        assert cam.alive()
        status = mesh.stats("camera", "cam0")
        assert status.state == "ready" and "Traceback" not in cam.log()
        assert sum(expected.values()) >= 15 + 15
        assert growth_mb < MAX_GROWTH_MB, f"camera grew {growth_mb:.1f} MB"
        assert "rejected (undecodable)" in cam.log()  # logged, at a limited rate
        assert cam.log().count("rejected (undecodable)") < 15
