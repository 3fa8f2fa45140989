"""The recording options without processes: source specs, split names, up --foxglove."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

from services.recorder.record import split_paths
from services.sources.recording import RecordingSource, claims, parse_spec
from shared.settings import UsageError


def test_source_specs():
    assert parse_spec("run.mcap") == (Path("run.mcap"), "", 1.0, "", "")
    assert parse_spec("run.mcap#/cam0/image_raw") == (Path("run.mcap"), "/cam0/image_raw", 1.0, "", "")
    assert parse_spec("bag#topic=/a/b&rate=2") == (Path("bag"), "/a/b", 2.0, "", "")
    assert parse_spec("r.mcap#/c/image_raw&depth=/c/depth&camera_info=/c/camera_info") == (
        Path("r.mcap"),
        "/c/image_raw",
        1.0,
        "/c/depth",
        "/c/camera_info",
    )
    for bad in ("run.mcap#rate=0", "run.mcap#rate=x", "run.mcap#speed=2"):
        with pytest.raises(UsageError):
            parse_spec(bad)


def test_what_is_a_recording(tmp_path):
    bag = tmp_path / "bag"
    bag.mkdir()
    assert not claims(str(bag))
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    assert claims(str(bag)) and claims(str(tmp_path / "x.mcap#/t")) and not claims("video.mp4")
    with pytest.raises(UsageError, match="not found"):
        RecordingSource(str(tmp_path / "missing.mcap"))
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(UsageError):
        RecordingSource(str(tmp_path / "junk.mcap"))


def test_split_names_follow_ros2_bag_record():
    assert list(split_paths("out/run.mcap", split=False)) == [Path("out/run.mcap")]
    assert list(itertools.islice(split_paths("out/run.mcap", split=True), 2)) == [
        Path("out/run_0.mcap"),
        Path("out/run_1.mcap"),
    ]
    assert list(itertools.islice(split_paths("out/run", split=False), 2)) == [
        Path("out/run/run_0.mcap"),
        Path("out/run/run_1.mcap"),
    ]


def test_up_foxglove_starts_the_server_as_a_child(shared_data):
    from services.up.launcher import UpSettings, plan

    children, _, _ = plan(
        UpSettings(source="synthetic", assets=str(shared_data), foxglove=True, foxglove_args="--port 8799")
    )
    argv = {c.name: c.argv for c in children}["foxglove"]
    assert argv[3] == "foxglove" and argv[-2:] == ["--port", "8799"]
