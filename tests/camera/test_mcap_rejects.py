"""#26: MCAP records out of order, repeated, damaged, extreme or cut short never end the
recording source with a traceback: each is counted as ``rejected.mcap.<reason>`` and skipped,
the other frames still replay (in process, and through a real camera process); and random damage
to a good file gives frames, rejections or (at open) a one-line UsageError, nothing else."""

from __future__ import annotations

import collections

import numpy as np
import pytest

from services.sources.recording import RecordingSource
from services.sources.rejects import Rejected
from services.sources.source import EndOfStream
from shared import messages as m
from shared.settings import UsageError
from tests.camera import mcap_cases

BUILDERS = [mcap_cases.disordered, mcap_cases.bad_chunk, mcap_cases.cut_short]


def replay(spec: str) -> tuple[list[int], collections.Counter]:
    """The stamps of the frames the source returns, and every rejection counted."""
    source = RecordingSource(spec)
    source.realtime = False
    stamps, counted = [], collections.Counter()
    try:
        while True:
            try:
                source.read()
            except Rejected as exc:
                counted[exc.counter] += 1
                continue
            except EndOfStream:
                break
            stamps.append(source.stamp_ns)
    finally:
        source.close()
    counted.update(source.rejects.counts)
    return stamps, counted


@pytest.mark.parametrize("build", BUILDERS, ids=lambda b: b.__name__)
def test_each_bad_record_is_counted_and_skipped(tmp_path, build):
    built = build(tmp_path / "rec.mcap")
    stamps, counted = replay(str(built.path))
    assert stamps == built.replayed
    assert counted == built.rejected


def test_random_damage_is_frames_rejections_or_a_usage_error(tmp_path):
    good = tmp_path / "good.mcap"
    mcap_cases.write(good, [(mcap_cases.BASE + k, mcap_cases.frame(k)) for k in range(8)])
    raw = good.read_bytes()
    rng = np.random.default_rng(26)
    outcomes: collections.Counter = collections.Counter()
    for i in range(150):
        damaged = bytearray(raw)
        for _ in range(int(rng.integers(1, 8))):
            damaged[int(rng.integers(0, len(damaged)))] = int(rng.integers(0, 256))
        if rng.random() < 0.2:
            damaged = damaged[: int(rng.integers(8, len(damaged)))]
        path = tmp_path / f"damaged-{i}.mcap"
        path.write_bytes(bytes(damaged))
        try:
            stamps, counted = replay(str(path))
        except UsageError as exc:  # at open: the file is not a recording any more
            assert "\n" not in str(exc)
            outcomes["usage error"] += 1
            continue
        assert len(stamps) <= 8 and stamps == sorted(set(stamps))
        outcomes["replayed"] += 1
        path.unlink()
    print("random damage:", dict(outcomes))
    assert outcomes["replayed"] > 0, outcomes


def test_a_camera_replays_a_bad_recording_to_its_end(mesh, tmp_path):
    built = mcap_cases.disordered(tmp_path / "bad.mcap")
    frames, statuses = [], []
    subs = [
        mesh.session.declare_subscriber(
            "vm/cam0/frame", lambda s: frames.append(m.decode(s.payload.to_bytes(), m.Frame))
        ),
        mesh.session.declare_subscriber(
            "vm/svc/camera/cam0/status", lambda s: statuses.append(m.decode(s.payload.to_bytes(), m.Status))
        ),
    ]
    cam = mesh.start("camera", "camera", "--source", str(built.path), "--no-loop")
    try:
        assert cam.wait(60) == 0, cam.log()[-3000:]
    finally:
        for sub in subs:
            sub.undeclare()
    assert "Traceback" not in cam.log()
    last = [s for s in statuses if s.state == "end_of_stream"][-1]
    assert {k: v for k, v in last.counters.items() if k.startswith("rejected.")} == built.rejected
    # Live flow: a subscriber late by a frame may miss the first; every frame it got is in order.
    got = [f.stamp_ns for f in frames]
    assert got == [s for s in built.replayed if s in got] and got[-1] == built.replayed[-1]


@pytest.mark.parametrize("plugin", ["MCAP", "SQLITE3"])
def test_a_ros2_bag_with_bad_records(tmp_path, plugin):
    """A ``ros2 bag`` folder (rosbags' Writer, as ``ros2 bag record`` makes them) whose image
    records repeat, go back in time and hold bytes that are not an Image."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from shared import rosmsg

    order = [0, 1, 1, 0, 2]
    with Writer(tmp_path / "bag", version=9, storage_plugin=getattr(StoragePlugin, plugin)) as writer:
        conn = writer.add_connection(mcap_cases.TOPIC, rosmsg.IMAGE, typestore=rosmsg.typestore("jazzy"))
        for i, k in enumerate(order):
            writer.write(conn, mcap_cases.BASE + i, mcap_cases.frame(k))
        writer.write(conn, mcap_cases.BASE + 10, b"\x00\x01\x00\x00garbage")
        writer.write(conn, mcap_cases.BASE + 11, mcap_cases.frame(3))
    stamps, counted = replay(str(tmp_path / "bag"))
    assert stamps == [mcap_cases.BASE + k * mcap_cases.STEP for k in (0, 1, 2, 3)]
    assert counted == {"rejected.mcap.duplicate": 1, "rejected.mcap.out_of_order": 1, "rejected.mcap.undecodable": 1}


@pytest.mark.parametrize("build", BUILDERS, ids=lambda b: b.__name__)
def test_a_seek_counts_the_frames_read_returns(tmp_path, build):
    """How a resumed lossless run lands on the frame of its first seq not retired: refused
    records before it do not count."""
    built = build(tmp_path / "rec.mcap")
    source = RecordingSource(str(built.path))
    source.realtime = False
    try:
        for k, stamp in enumerate(built.replayed):
            source.seek(k)
            while True:
                try:
                    source.read()
                    break
                except Rejected:
                    continue
            assert source.stamp_ns == stamp, k
    finally:
        source.close()
