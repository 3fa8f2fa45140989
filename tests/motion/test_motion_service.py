"""``visionmesh motion`` as a process: Motion for every frame, the --filters chain as mono8 Frames."""

from __future__ import annotations

import queue
import subprocess
import time

import cv2
import numpy as np

from shared import messages as m
from shared.procs import visionmesh
from tests.motion.scene import write_scene


def test_motion_and_filtered_frames(mesh, shared_data, tmp_path):
    places = write_scene(shared_data, tmp_path / "scene", 4, 4, 2)
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    subs = [
        mesh.session.declare_subscriber(f"vm/cam0/{k}", lambda s, k=k: inbox.put((k, s)))
        for k in ("motion", "filtered")
    ]
    motion = mesh.start("motion", "motion", "--instance", "motion", "--filters", "gray,blur:5,canny:50:150")
    mesh.wait_ready("motion", "motion", proc=motion)
    camera = mesh.start("camera", "camera", "--source", str(tmp_path / "scene"), "--fps", "5", "--no-loop")
    assert camera.wait(60) == 0, camera.log_tail()
    got: dict[str, dict[int, object]] = {"motion": {}, "filtered": {}}
    # Live flow: the first put of a freshly declared publisher (the camera's first frame, the
    # stage's first Motion or filtered frame) can go out before Zenoh's routes to its subscriber
    # are set up, and is dropped, as live flow allows. So each stream may lack its first frame
    # (no other), and the wait ends when all came, or all but that one and nothing for 2 s.
    deadline, quiet_since = time.monotonic() + 20, time.monotonic()
    while time.monotonic() < deadline and min(len(v) for v in got.values()) < len(places):
        if min(len(v) for v in got.values()) == len(places) - 1 and time.monotonic() - quiet_since > 2:
            break
        try:
            kind, sample = inbox.get(timeout=0.2)
        except queue.Empty:
            continue
        quiet_since = time.monotonic()
        expected_type = m.Motion if kind == "motion" else m.Frame
        msg = m.decode(sample.payload.to_bytes(), expected_type, str(sample.encoding))
        got[kind][msg.seq] = msg
    for sub in subs:
        sub.undeclare()
    for kind, seqs in got.items():
        assert sorted(seqs) in (list(range(len(places))), list(range(1, len(places)))), (kind, sorted(seqs))
    for seq, place in enumerate(places):
        if seq not in got["motion"] or seq not in got["filtered"]:
            continue  # the first frame, dropped on one of the streams (see above)
        mo = got["motion"][seq]
        if place is None and seq < 4:
            assert mo.boxes == [] and mo.moving_fraction == 0.0
        if place is not None and seq > 4:  # the pasted person, seen from its second place on
            x, y = place
            assert any(b[0] <= x + 173 and b[2] >= x for b in mo.boxes), (seq, place, mo.boxes)
        frame = got["filtered"][seq]
        assert (frame.encoding, frame.width, frame.height) == ("mono8", 768, 432)
        src = cv2.imread(str(tmp_path / "scene" / f"{seq:04d}.png"))
        expected = cv2.Canny(cv2.GaussianBlur(cv2.cvtColor(src, cv2.COLOR_BGR2GRAY), (5, 5), 0), 50, 150)
        assert np.array_equal(np.frombuffer(frame.data, np.uint8).reshape(432, 768), expected)
    counters = mesh.stats("motion", "motion").counters
    assert counters["frames_processed"] == counters["frames_filtered"] in (len(places) - 1, len(places))


def test_bad_motion_flags_stop_with_one_line():
    for flags, message in (
        (["--filters", "gray,sharpen"], "unknown filter 'sharpen'"),
        (["--mask", "0:0 1:1"], "needs at least 3 points"),
        (["--sensitivity", "0"], "sensitivity"),
    ):
        run = subprocess.run(visionmesh("motion", *flags), capture_output=True, text=True, timeout=60)
        assert run.returncode == 2 and message in run.stderr and "Traceback" not in run.stderr, run.stderr
        assert len(run.stderr.strip().splitlines()) == 1
