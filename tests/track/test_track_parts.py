"""``visionmesh track``'s own parts: the camera's stamping of a file, MOTChallenge rows, and its
one-line errors (real processes)."""

from __future__ import annotations

import subprocess

import cv2
import pytest

from services.sources.source import open_source
from services.track.frames import CameraFrames
from services.track.records import mot_rows, unique_text
from shared import messages as m
from tests.helpers_up import DEMO_VIDEO
from tests.track.helpers import REPO, track_argv


def _track(track_id: int, box: list[float], state: m.TrackState = "tracked") -> m.Track:
    return m.Track(
        track_id=track_id,
        class_id=0,
        label="person",
        score=0.9,
        box=box,
        velocity=[0.0, 0.0],
        age_s=1.0,
        hits=3,
        state=state,
    )


def test_mot_rows_are_matched_tracks_top_left_and_size():
    rows = mot_rows(7, [_track(3, [10.0, 20.0, 40.0, 80.0]), _track(4, [0.0, 0.0, 5.0, 5.0], "lost")])
    assert rows == ["7,3,10.00,20.00,30.00,60.00,0.9000,-1,-1,-1"]  # a lost track's box is a guess
    assert unique_text({"car": 2, "person": 6}) == "person=6, car=2"


def test_frames_carry_the_camera_stamps_of_a_file(shared_data):
    """Run start + the file's own timestamps (CAP_PROP_POS_MSEC, read here with OpenCV alone),
    seqs from 0, the pixels as decoded: the camera's rule for a file (docs/time.md)."""
    path = str(shared_data / DEMO_VIDEO)
    source = open_source(path)
    frames = CameraFrames(source, "cam0")
    reference = cv2.VideoCapture(path)
    try:
        for (img, frame), seq in zip(frames, range(5)):
            ok, expected = reference.read()
            assert ok
            offset_ns = round(reference.get(cv2.CAP_PROP_POS_MSEC) * 1e6)
            assert (frame.seq, frame.camera_id, frame.encoding) == (seq, "cam0", "bgr8")
            assert frame.stamp_ns == frames.run_start_ns + offset_ns
            assert (img == expected).all() and bytes(frame.data) == expected.tobytes()
    finally:
        source.close()
        reference.release()
    status = frames.end_of_stream("host", 1)
    assert status.info["last_seq"] == str(frames.seq - 1) and status.info["stream"] == frames.stream


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["/no/such/video.mp4"], "source not found: /no/such/video.mp4"),
        (["demo", "--no-such-flag"], "unrecognized arguments: --no-such-flag"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, says):
    done = subprocess.run(track_argv(*args), capture_output=True, text=True, timeout=120, cwd=REPO)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and lines[0].startswith("visionmesh track: error: ") and says in lines[0], done.stderr
