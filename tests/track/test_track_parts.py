"""``visionmesh track``'s own parts: the camera's stamping of a file, MOTChallenge rows, and its
one-line errors (real processes)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import cv2
import pytest

from services.sources.source import open_source
from services.track.frames import CameraFrames
from services.track.outputs import TrackFiles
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


def test_runs_are_numbered_as_detect_numbers_them(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    folders = []
    for _ in range(2):
        files = TrackFiles(save=False, save_txt=True, show_trails=False, json_out=None, save_dir=None)
        files.start("clip.mp4", 10.0)
        files.close()
        folders.append(files.save_dir)
    assert folders == [Path("runs/track/track"), Path("runs/track/track2")]
    assert (tmp_path / "runs/track/track/mot/clip.txt").is_file()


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


def test_two_sources_are_two_cameras_each_with_its_video(shared_data, tmp_path):
    """A folder of COCO images of mixed sizes, twice: cam0 and cam1, a video each with every
    image (OpenCV's writer drops a frame of another size: they are fitted to the first)."""
    images = shared_data / "images"
    n = len([p for p in images.iterdir() if p.suffix == ".jpg"])
    argv = track_argv(str(images), str(images), "--assets", str(shared_data), "--save", "--save-dir", str(tmp_path))
    done = subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=REPO)
    assert done.returncode == 0, done.stderr[-3000:]
    assert [line.split(":")[0] for line in done.stdout.splitlines()] == [
        f"unique cam0 ({images})",
        f"unique cam1 ({images})",
    ]
    assert f"image 2/2 (frame {n}/{n}) {images}: " in done.stderr
    for name in ("images.mp4", "images_1.mp4"):
        cap = cv2.VideoCapture(str(tmp_path / name))
        frames = 0
        while cap.grab():
            frames += 1
        cap.release()
        assert frames == n, name
