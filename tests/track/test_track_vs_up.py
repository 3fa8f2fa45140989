"""``visionmesh track`` on the demo video against ``visionmesh up --flow lossless --no-loop`` on
it, both real processes with the real model: the same unique counts (six persons, as the video's
description says: six people walk in one at a time), the same objects (track id, new and end)
and every event at the same frame, and its files: MOTChallenge rows, an annotated video of every frame, JSON Lines."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from shared.procs import ManagedProcess, free_port
from tests.helpers_up import DEMO_VIDEO, LOSSLESS_ONCE, QUIET, on_assets, start_up
from tests.reliability.lossless_run import PERSONS
from tests.reliability.lossless_run import frame_count as count_frames
from tests.track.helpers import REPO, track_argv


def objects(events: list[dict]) -> set[tuple[int, str, str]]:
    """(track id, kind, label) of every new and end event."""
    return {(e["track_id"], e["kind"], e["label"]) for e in events if e["kind"] in ("new", "end")}


def when(events: list[dict]) -> list[tuple[int, str, int]]:
    """(track id, kind, frame seq) of every event, in order."""
    return [(e["track_id"], e["kind"], e["seq"]) for e in events]


def read_mot(path: Path) -> list[list[str]]:
    with open(path, newline="") as f:
        return list(csv.reader(f))


@pytest.mark.timeout(900)  # two demo runs at once on a loaded machine
def test_track_counts_what_up_lossless_counts(shared_data, tmp_path):
    video = shared_data / DEMO_VIDEO
    summary, events_log, out = tmp_path / "s.json", tmp_path / "events.jsonl", tmp_path / "track"
    up = start_up(
        tmp_path,
        *LOSSLESS_ONCE,
        *on_assets(shared_data),
        "--summary-json",
        str(summary),
        "--events-log",
        str(events_log),
        "--http",
        f"127.0.0.1:{free_port()}",
        *QUIET,
    )
    args = [str(video), "--assets", str(shared_data), "--save", "--save-txt", "--show-trails"]
    track = ManagedProcess(
        "track", track_argv(*args, "--save-dir", str(out), "--json-out", str(out / "t.jsonl")), tmp_path, cwd=REPO
    )
    try:  # both at once: each takes about a minute on a loaded machine
        track_code, up_code = track.wait(600), up.wait(600)
    finally:
        track.stop()
        up.stop()
    assert track_code == 0, track.log_tail(3000)
    assert up_code == 0, up.log_tail(3000)

    cam = json.loads(summary.read_text())["cameras"]["cam0"]
    log = track.log()
    print("up unique:", cam["unique"], "| track:", [line for line in log.splitlines() if line.startswith("unique")])
    assert cam["unique"] == {"person": PERSONS}
    assert "unique: person=6" in log.splitlines()
    progress = [line for line in log.splitlines() if line.startswith("video 1/1 ")]
    assert len(progress) == 1394 and progress[-1].startswith("video 1/1 (frame 1394/1394) ")
    assert any(
        line.startswith("Speed: ") and line.endswith("ms track per image at shape (1, 3, 416, 416)")
        for line in log.splitlines()
    )

    records = [json.loads(line) for line in (out / "t.jsonl").read_text().splitlines()]
    frames, end = records[:-1], records[-1]
    assert [r["frame"] for r in frames] == list(range(1, 1395)) and end["unique"] == {"person": PERSONS}
    our_events = [e for r in records for e in r["events"]]
    their_events = [e for e in map(json.loads, events_log.read_text().splitlines()) if e["camera_id"] == "cam0"]
    ours = objects(our_events)
    print("track objects:", sorted(ours))
    assert ours == objects(their_events)
    # The same frames give the same events: each one, update events too, at the same seq.
    assert when(our_events) == when(their_events)
    assert len({t for t, kind, _label in ours if kind == "new"}) == PERSONS

    rows = read_mot(out / "mot" / "one-by-one-person-detection.txt")
    assert rows and all(len(r) == 10 and r[7:] == ["-1", "-1", "-1"] for r in rows)
    assert all(1 <= int(r[0]) <= 1394 and float(r[4]) > 0 and float(r[5]) > 0 and 0 < float(r[6]) <= 1 for r in rows)
    assert {int(r[1]) for r in rows} == {t for t, _kind, _label in ours}
    assert [int(r[0]) for r in rows] == sorted(int(r[0]) for r in rows)  # by frame, as MOTChallenge reads them

    assert count_frames(out / "one-by-one-person-detection.mp4") == count_frames(video) == 1394
