"""A real tracker process started on a damaged state folder (#26): random bytes, a truncated
checkpoint, the older layout that raised ``KeyError: 'run_id'`` on every start, a journal of
random bytes. Each time the tracker must come up (no crash loop), move the file aside with the
reason in its name, log an error, say it in ``info["checkpoint"]``, and, once frames come,
name the frame its counts restarted at.
"""

from __future__ import annotations

import os
import random
import time

import msgspec
import pytest
import zenoh

from shared import checkpoint
from shared import messages as m
from shared.procs import wait_for


def detections(seq: int) -> m.Detections:
    return m.Detections(
        camera_id="cam0",
        seq=seq,
        stamp_ns=1_000_000_000 + seq * 40_000_000,
        stream="run1",
        width=640,
        height=480,
        model="m",
        instance="det",
        preprocess_ms=0.0,
        inference_ms=0.0,
        postprocess_ms=0.0,
        publish_ns=time.time_ns(),
        detections=[m.Detection(class_id=0, label="person", score=0.9, box=[10.0, 10.0, 50.0, 90.0])],
    )


def good_checkpoint_bytes(tmp_path) -> bytes:
    from services.tracker.durability import CheckpointFile, TrackerCheckpoint

    path = tmp_path / "good.state"
    CheckpointFile(path).save(TrackerCheckpoint(run_id="trk#abc123", event_id=0, cameras={}))
    return path.read_bytes()


CASES = {
    "random-bytes": (lambda tmp: os.urandom(4096), "corrupt: not a state file"),
    "truncated": (lambda tmp: good_checkpoint_bytes(tmp)[:-5], "corrupt: truncated"),
    "old-layout": (
        lambda tmp: msgspec.msgpack.encode({"cameras": {}, "event": 3, "tracks": []}),
        "corrupt: older layout without a run id",
    ),
}


def start_tracker(mesh, state_dir, *extra: str):
    """A lossless tracker ``trk`` on ``state_dir``, once ready."""
    proc = mesh.start(
        "tracker",
        "tracker",
        "--instance",
        "trk",
        "--flow",
        "lossless",
        "--state-dir",
        str(state_dir),
        "--no-thumbnails",
        *extra,
    )
    mesh.wait_ready("tracker", "trk", timeout=120, proc=proc)
    return proc


def info(mesh) -> dict:
    return mesh.stats("tracker", "trk").info


@pytest.mark.timeout(300)
@pytest.mark.parametrize("case", list(CASES))
def test_damaged_checkpoint_is_said_loudly_and_set_aside(mesh, tmp_path, case):
    make, expected = CASES[case]
    state_dir = tmp_path / "state"
    state_dir.mkdir()
    (state_dir / "tracker-trk.state").write_bytes(make(tmp_path))
    proc = start_tracker(mesh, state_dir)
    note = info(mesh).get("checkpoint", "")
    assert note.startswith(expected) and note.endswith("counts restarted"), note
    assert not (state_dir / "tracker-trk.state").exists() or checkpoint.read(state_dir / "tracker-trk.state")
    assert any(p.name.startswith("tracker-trk.state.bad-") for p in state_dir.iterdir())
    assert "ERROR" in proc.log() and expected in proc.log()
    assert mesh.stats("tracker", "trk").counters.get("rejected.state.checkpoint") == 1

    pub = mesh.session.declare_publisher("vm/cam0/detections", encoding=zenoh.Encoding(m.Detections.wire_encoding()))
    seq = 17  # a camera that resumes its run after the tracker lost its state
    assert wait_for(
        lambda: pub.put(m.encode(detections(seq))) or info(mesh).get("checkpoint", "").endswith(f"at frame {seq}"),
        60,
        0.2,
        procs=[proc],
    ), info(mesh)
    pub.undeclare()
    assert proc.alive()


@pytest.mark.timeout(300)
def test_damaged_journal_is_said_loudly(mesh, tmp_path):
    state_dir = tmp_path / "state"
    state_dir.mkdir()
    (state_dir / "tracker-trk.events").write_bytes(b"VMJOURN\0\x02\x00" + random.Random(7).randbytes(2000))
    proc = start_tracker(mesh, state_dir)
    note = info(mesh).get("checkpoint", "")
    assert note.startswith("journal corrupt"), note
    assert any(p.name.startswith("tracker-trk.events.bad-") for p in state_dir.iterdir())
    assert "ERROR" in proc.log()
