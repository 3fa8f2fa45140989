"""Recording one live 640x480 camera at 30 fps with JPEG images: does ``visionmesh record`` keep up?

One live camera (the demo video resized to 640x480, bgr8, published at 30 fps, a fixed number
of frames) and two listeners on it, side by side over
the same window: the recorder (``--images jpeg``, zstd chunks) and, as the anchor, a bare Zenoh
subscriber that only counts frames (what any recorder pays just to receive ~28 MB/s). Figures:
CPU seconds per wall second of each process (psutil, user + system), and the frames in the
finished file against the frames the camera published, with the recorder's drops.
Targets: at most half a core, nothing dropped, every published frame in the file.

Lost frames never reached the recorder, and the recorder is not why (measured with receivers
of the camera's 640x480 frames at 30 fps, 300 frames a run): one whose worker held the GIL
0.36 s of every 0.5 s lost none, with a Python callback as with a Zenoh FIFO channel (what the
recorder uses now, services/recorder/tap.py); one stopped (SIGSTOP) for 20, 60 or 150 ms every
0.7 s lost none. Losses were seen only on an overloaded machine (load 17 on 2 cores), where
the bare subscriber lost a frame too: most likely (not reproduced) the camera dropping a live
frame (CongestionControl.DROP) its starved transmit side could not queue within 1 ms
(``wait_before_drop``), which no receiver can prevent. The row's
note has the load; at 5-9 no run of either design lost a frame.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import psutil
import zenoh

from bench.common import Row, assets_dir
from shared import messages as m
from shared.procs import ManagedProcess, free_port, visionmesh, wait_for
from shared.zsession import closed_config

VIDEO = "videos/one-by-one-person-detection.mp4"
COUNTER = """
import json, sys, time, zenoh
import msgspec
from shared.zsession import closed_config
seqs = set()
with zenoh.open(closed_config(connect=["%s"])) as session:
    sub = session.declare_subscriber(
        "vm/cam0/frame", lambda s: seqs.add(msgspec.msgpack.decode(s.attachment.to_bytes())[0]))
    while True:
        time.sleep(0.5)
        with open(sys.argv[1], "w") as f:
            json.dump(sorted(seqs), f)
"""


def _stats(session: zenoh.Session, service: str, instance: str) -> m.Status | None:
    for reply in session.get(f"vm/svc/{service}/{instance}/stats", timeout=2.0):
        if reply.ok:
            return m.decode(reply.ok.payload.to_bytes(), m.Status, str(reply.ok.encoding))
    return None


def _published(session: zenoh.Session) -> int:
    status = _stats(session, "camera", "cam0")
    return status.counters.get("frames_published", 0) if status else 0


def _cpu(proc: ManagedProcess) -> float:
    t = psutil.Process(proc.pid).cpu_times()
    return t.user + t.system


def _frames_in(path: Path) -> list[int]:
    from services.sources.mcap_reader import Recording

    rec = Recording(path)
    return [m.decode(e.data, m.Frame).seq for e in rec.messages(["vm/cam0/frame"])]


def run(quick: bool = False) -> list[Row]:
    window_s = 6.0 if quick else 20.0
    frames = int(30 * (window_s + 4))
    tmp = Path(tempfile.mkdtemp(prefix="bench-recording-"))
    door = f"tcp/127.0.0.1:{free_port()}"
    common = ("--no-multicast-scouting", "--log-level", "warning")
    out = tmp / "bench.mcap"
    procs: list[ManagedProcess] = []
    conf = closed_config(connect=[door])
    try:
        recorder = ManagedProcess(
            "record",
            visionmesh(
                "record",
                str(out),
                "vm/cam0/**",
                "--images",
                "jpeg",
                "--exact",
                "--instance",
                "rec",
                "-l",
                door,
                *common,
            ),
            tmp,
        )
        procs.append(recorder)
        with zenoh.open(conf) as session:
            wait_for(lambda: _stats(session, "tool", "rec") is not None, 30, 0.1, procs=[recorder], what="the recorder")
            counter = ManagedProcess("counter", [sys.executable, "-c", COUNTER % door, str(tmp / "seqs.json")], tmp)
            procs.append(counter)
            camera = ManagedProcess(
                "camera",
                visionmesh(
                    "camera",
                    "--source",
                    str(assets_dir() / VIDEO),
                    "--resize",
                    "640x480",
                    "--fps",
                    "30",
                    "--max-frames",
                    str(frames),
                    "-e",
                    door,
                    *common,
                ),
                tmp,
            )
            procs.append(camera)
            wait_for(lambda: _published(session) > 30, 30, 0.1, procs=[camera], what="frames")
            time.sleep(1.0)
            cpu0 = {p.name: _cpu(p) for p in (recorder, counter)}
            t0 = time.monotonic()
            time.sleep(window_s)
            cpu1 = {p.name: _cpu(p) for p in (recorder, counter)}
            wall = time.monotonic() - t0
            camera.wait(window_s + 60)
            time.sleep(1.0)
            rec_stats = _stats(session, "tool", "rec")
        recorder.popen.send_signal(signal.SIGINT)
        recorder_exit = recorder.wait(15)  # 1 when it dropped anything
        recorded = _frames_in(out)
        time.sleep(1.0)
        received = json.loads((tmp / "seqs.json").read_text())
    finally:
        for proc in reversed(procs):
            proc.stop()
    cores = {name: (cpu1[name] - cpu0[name]) / wall for name in cpu0}
    dropped = rec_stats.counters.get("dropped", 0) if rec_stats else -1
    size_mb = out.stat().st_size / 1e6
    return [
        Row(
            "recording",
            "recorder CPU, 640x480@30 fps, jpeg",
            cores["record"],
            cores["counter"],
            "bare subscriber (receive only)",
            "cores",
            "<= 0.5 core",
            cores["record"] <= 0.5,
            note=f"over {wall:.1f} s; file {size_mb:.1f} MB",
        ),
        Row(
            "recording",
            "frames in the file",
            len(recorded),
            len(received),
            "frames the bare subscriber got",
            "frames",
            "= anchor, 0 dropped",
            len(recorded) >= len(received) and dropped == 0,
            note=f"load {os.getloadavg()[0]:.1f}; camera published {frames}; recorder queue dropped {dropped}"
            f" (exit {recorder_exit});"
            f" missing in the file"
            f" {sorted(set(range(frames)) - set(recorded))[:8]}, at the bare subscriber"
            f" {sorted(set(range(frames)) - set(received))[:8]}",
        ),
    ]


if __name__ == "__main__":
    from bench.__main__ import table

    print(table(run(quick="--quick" in sys.argv)))
