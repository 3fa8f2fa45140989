"""The tracker's state files, alone: checkpoint and journal that cannot lie (#26).

Each damaged file is built here byte by byte (random bytes, a cut, a flipped bit, an older
layout, a version from the future), and the reader must move it aside with the reason in its
name and say so in its note, never return something made up, and never run code from it.
"""

from __future__ import annotations

import os
import pickle
import struct

import msgspec
import numpy as np
import pytest

from services.tracker import object_state
from services.tracker.durability import (
    CHECKPOINT_VERSION,
    JOURNAL_MAGIC,
    CheckpointFile,
    EventJournal,
    TrackerCheckpoint,
)
from services.tracker.spatial import Spatial
from shared import checkpoint
from shared import messages as m
from tests import samples


def aside(folder, name):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(f"{name}.bad-"))


def sample_checkpoint() -> TrackerCheckpoint:
    return TrackerCheckpoint(run_id="trk#abc123", event_id=42, cameras={"cam0": {"next_seq": 7}})


def test_checkpoint_round_trip_is_framed_and_atomic(tmp_path):
    f = CheckpointFile(tmp_path / "t.state")
    f.save(sample_checkpoint())
    data = (tmp_path / "t.state").read_bytes()
    assert data.startswith(checkpoint.MAGIC)
    assert f.load().value == sample_checkpoint() and not f.load().note
    assert [p.name for p in tmp_path.iterdir()] == ["t.state"]  # no temporary file left


@pytest.mark.parametrize(
    "damage, reason",
    [
        (lambda d: os.urandom(len(d)), "not a state file"),
        (lambda d: d[: len(d) // 2], "truncated"),
        (lambda d: d[:10], "truncated"),
        (lambda d: d[:-1] + bytes([d[-1] ^ 1]), "checksum mismatch"),
        (lambda d: d + b"x", "bytes after the end"),
    ],
    ids=["random", "truncated", "truncated-header", "bit-flip", "trailing"],
)
def test_damaged_checkpoint_is_moved_aside_with_its_reason(tmp_path, damage, reason):
    path = tmp_path / "t.state"
    f = CheckpointFile(path)
    f.save(sample_checkpoint())
    path.write_bytes(damage(path.read_bytes()))
    loaded = f.load()
    assert loaded.value is None and loaded.trouble
    assert loaded.note.startswith("corrupt: ") and reason in loaded.note
    assert not path.exists()
    [moved] = aside(tmp_path, "t.state")
    assert reason.replace(" ", "-") in moved
    assert f.load().value is None and not f.load().note  # the next start meets nothing


def test_unknown_version_is_set_aside(tmp_path):
    path = tmp_path / "t.state"
    checkpoint.write(path, msgspec.msgpack.encode(sample_checkpoint()), CHECKPOINT_VERSION + 5)
    loaded = CheckpointFile(path).load()
    assert loaded.value is None and loaded.trouble
    assert loaded.note.startswith(f"unknown version {CHECKPOINT_VERSION + 5}")
    assert aside(tmp_path, "t.state")


def test_version_1_is_migrated(tmp_path):
    path = tmp_path / "t.state"
    old = {"run_id": "trk#abc123", "event_id": 42, "cameras": {"cam0": {"next_seq": 7}}, "spatial": b""}
    path.write_bytes(msgspec.msgpack.encode(old))  # the unframed layout of version 1
    loaded = CheckpointFile(path).load()
    assert loaded.value == sample_checkpoint()
    assert loaded.note == "migrated from version 1" and not loaded.trouble


def test_older_layout_without_run_id_is_refused_not_a_crash(tmp_path):
    path = tmp_path / "t.state"
    path.write_bytes(msgspec.msgpack.encode({"cameras": {}, "event": 3}))
    loaded = CheckpointFile(path).load()
    assert loaded.value is None and loaded.trouble
    assert "older layout without a run id" in loaded.note


class _Boom:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))  # unpickling this creates the marker file


def test_pickled_3d_state_is_refused_and_never_unpickled(tmp_path):
    marker = tmp_path / "unpickled"
    path = tmp_path / "t.state"
    old = {"run_id": "trk#abc123", "event_id": 1, "cameras": {}, "spatial": pickle.dumps(_Boom(str(marker)))}
    path.write_bytes(msgspec.msgpack.encode(old))
    loaded = CheckpointFile(path).load()
    assert loaded.value is None and loaded.trouble
    assert "pickled 3D state" in loaded.note and "start afresh" in loaded.note
    assert not marker.exists()


def event(i: int) -> m.TrackEvent:
    return samples.event("new", i, seq=i, stamp_ns=i, event_id=i, tracker="trk#abc123")


def test_journal_round_trip_and_torn_tail(tmp_path):
    path = tmp_path / "t.events"
    j = EventJournal(path)
    for i in range(5):
        j.append(event(i))
    j.close()
    with open(path, "ab") as f:  # a kill in the middle of the sixth write
        f.write(struct.pack("<II", 500, 0) + b"abc")
    j2 = EventJournal(path)
    loaded = j2.load()
    assert [e.event_id for e in loaded.value] == list(range(5)) and not loaded.trouble
    j2.append(event(5))  # appended after the good records, not after the torn bytes
    j2.close()
    assert [e.event_id for e in EventJournal(path).load().value] == list(range(6))


def test_damaged_journal_keeps_what_came_before_and_is_set_aside(tmp_path):
    path = tmp_path / "t.events"
    j = EventJournal(path)
    for i in range(4):
        j.append(event(i))
    j.close()
    data = bytearray(path.read_bytes())
    data[-3] ^= 0xFF  # inside the last record's payload
    path.write_bytes(bytes(data))
    loaded = EventJournal(path).load()
    assert [e.event_id for e in loaded.value] == [0, 1, 2]
    assert loaded.trouble and "checksum mismatch" in loaded.note
    assert aside(tmp_path, "t.events")
    assert [e.event_id for e in EventJournal(path).load().value] == [0, 1, 2]


def test_random_journal_is_set_aside(tmp_path):
    path = tmp_path / "t.events"
    path.write_bytes(JOURNAL_MAGIC + os.urandom(300))
    loaded = EventJournal(path).load()
    assert loaded.trouble and loaded.value == [] and "journal" in loaded.note


def test_journal_version_1_is_migrated(tmp_path):
    path = tmp_path / "t.events"
    enc = msgspec.msgpack.Encoder()
    body = b"".join(len(p).to_bytes(4, "little") + p for p in (enc.encode(event(i)) for i in range(3)))
    path.write_bytes(body)
    loaded = EventJournal(path).load()
    assert [e.event_id for e in loaded.value] == [0, 1, 2] and loaded.migrated_from == 1
    assert path.read_bytes().startswith(JOURNAL_MAGIC)


def spatial_with_3d() -> Spatial:
    spatial = Spatial(0.5)
    for seq in range(6):
        for cam, x in (("cam0", 1.0), ("cam1", 1.1)):
            det = m.Detection(
                class_id=0, label="person", score=0.9, box=[10, 10, 50, 90], position_m=[x, 0.0, 3.0 + 0.1 * seq]
            )
            dets = m.Detections(
                camera_id=cam,
                seq=seq,
                stamp_ns=seq * 100_000_000,
                width=640,
                height=480,
                model="m",
                instance="d",
                preprocess_ms=0,
                inference_ms=0,
                postprocess_ms=0,
                publish_ns=0,
                detections=[det],
            )
            track = m.Track(
                track_id=1,
                class_id=0,
                label="person",
                score=0.9,
                box=[10, 10, 50, 90],
                velocity=[0, 0],
                age_s=0,
                hits=1,
                state="tracked",
            )
            spatial.on_tracks(dets, [track])
    return spatial


def test_3d_state_round_trips_without_pickle():
    spatial = spatial_with_3d()
    data = msgspec.msgpack.decode(msgspec.msgpack.encode(object_state.to_data(spatial)))
    back = object_state.from_data(data)
    assert isinstance(back, Spatial)
    assert back.unique_counts("cam0") == spatial.unique_counts("cam0")
    assert back.unique_counts("cam1") == spatial.unique_counts("cam1")
    a, b = spatial.motion["cam0"], back.motion["cam0"]
    assert np.array_equal(a._pos, b._pos) and a._rows == b._rows


@pytest.mark.parametrize("name", ["os:system", "builtins:eval", "subprocess:Popen", "services.nope:X"])
def test_3d_state_naming_another_class_is_refused(name):
    with pytest.raises(object_state.ObjectStateError):
        object_state.from_data(["object", name, []])


def test_state_folder_refusing_a_write_is_a_state_disk_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(checkpoint.StateDiskError) as err:
        checkpoint.write_atomic(blocker / "sub" / "t.state", b"x")
    assert err.value.message.startswith("state folder unwritable: ")
