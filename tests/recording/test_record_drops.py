"""A recorder that drops says so: in its Status while it runs (``dropped``, ``info["dropped"]``),
in its exit line, and with exit code 1. A recorder with the default queue drops nothing of a
steady camera-sized stream. The frames are built and counted here; the publisher blocks rather
than drops (as lossless flow does), so every frame the file lacks is one the recorder dropped."""

from __future__ import annotations

import re
import signal
import time

import numpy as np
import zenoh

from services.sources.mcap_reader import Recording
from shared import messages as m
from shared.procs import wait_for
from tests.samples import bgr_frame

KEY = "vm/cam0/frame"


def publish(session: zenoh.Session, count: int, shape: tuple[int, int], period_s: float) -> None:
    pub = session.declare_publisher(
        KEY, encoding=zenoh.Encoding(m.Frame.wire_encoding()), congestion_control=zenoh.CongestionControl.BLOCK
    )
    rng = np.random.default_rng(0)
    pixels = rng.integers(0, 256, (*shape, 3), np.uint8)
    start = time.monotonic()
    for seq in range(count):
        pixels[0, 0, 0] = seq % 256
        pub.put(m.encode(bgr_frame(pixels, seq=seq, stamp_ns=1_700_000_000_000_000_000 + seq, assignee="d0")))
        if period_s:  # pace like a camera: each frame at its time, whatever the put cost
            time.sleep(max(0.0, start + (seq + 1) * period_s - time.monotonic()))
    pub.undeclare()


def recorded_seqs(path) -> list[int]:
    from shared import rosmsg

    return [
        rosmsg.stamp_ns(rosmsg.deserialize(e.data, e.schema)) - 1_700_000_000_000_000_000
        for e in Recording(path).messages(["/cam0/image_raw"])
    ]


def stop(rec) -> int:
    rec.popen.send_signal(signal.SIGINT)
    return rec.wait(60)


def test_a_recorder_that_drops_says_how_many_and_exits_1(mesh, tmp_path):
    out = tmp_path / "tiny.mcap"
    frames = 200
    rec = mesh.start("record", "record", str(out), KEY, "--queue", "2", "--instance", "tiny")
    mesh.wait_ready("tool", "tiny", proc=rec)
    publish(mesh.session, frames, (240, 320), 0.0)  # as fast as it goes: a 2-message queue overflows
    wait_for(lambda: mesh.stats("tool", "tiny").counters.get("received", 0) >= frames, 30, what="every frame seen")
    status = mesh.stats("tool", "tiny")
    assert status.counters["dropped"] > 0 and "dropped" in status.info["dropped"], status
    assert stop(rec) == 1, rec.log()[-3000:]
    seqs = recorded_seqs(out)
    dropped = frames - len(seqs)
    assert dropped > 0 and seqs == sorted(set(seqs))
    line = re.search(r"recorded (\d+) of (\d+) messages .*: (\d+) DROPPED", rec.log())
    assert line, rec.log()[-3000:]
    assert tuple(map(int, line.groups())) == (len(seqs), frames, dropped)
    assert "0 frames never arrived" in rec.log()  # its own drops are not blamed on the network


def test_the_default_queue_drops_nothing_of_a_steady_camera(mesh, tmp_path):
    out = tmp_path / "steady.mcap"
    frames = 150
    rec = mesh.start("record", "record", str(out), KEY, "--instance", "steady")
    mesh.wait_ready("tool", "steady", proc=rec)
    publish(mesh.session, frames, (480, 640), 1 / 30)  # 640x480 at 30 fps, raw (lossless: stored as it came)
    wait_for(lambda: mesh.stats("tool", "steady").counters.get("written", 0) >= frames, 60, what="every frame written")
    status = mesh.stats("tool", "steady")
    assert status.counters.get("dropped", 0) == 0 and status.counters.get("frames_missed", 0) == 0, status
    assert stop(rec) == 0, rec.log()[-3000:]
    assert recorded_seqs(out) == list(range(frames))
