"""ROS 2 bridge: what ``visionmesh ros2`` adds on the way from the pipeline to a ROS subscriber.

Each figure is measured side by side with a raw Zenoh relay: a process that takes the same
messages and puts their bytes, unchanged, on another key. That is the hop any bridge costs; the
difference is the conversion to ROS (decode, build the message, CDR, attachment).

- latency: Detections put by this process -> Detection2DArray back here, p50, loopback;
- CPU: bridging 30 fps of 640x480 bgr8 frames to a subscribed ``/cam0/image_raw``, % of one core;
- encode: a 640x480 bgr8 Image, copies of the pixels and time, against one plain memcpy.

Also ``python -m bench.ros2 relay -e ENDPOINT``: the anchor relay itself.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from bench.common import Row, interleaved, median, python, ratio_row
from services.ros2 import wire
from shared import messages as m
from shared import rosmsg
from shared.procs import ManagedProcess, free_port, visionmesh, wait_for
from shared.zsession import closed_config
from tests.samples import bgr_frame, detections, person

RELAY_IN, RELAY_OUT = "bench/relay/in", "bench/relay/out"
CORE_TICKS = os.sysconf("SC_CLK_TCK")


def _session(listen: str | None = None, connect: str | None = None) -> zenoh.Session:
    return zenoh.open(closed_config(listen=[listen] if listen else [], connect=[connect] if connect else []))


def relay_main(endpoint: str) -> int:
    """Subscribe to RELAY_IN and put each payload, as it is, on RELAY_OUT."""
    with _session(connect=endpoint) as session:
        pub = session.declare_publisher(RELAY_OUT, express=True)
        sub = session.declare_subscriber(RELAY_IN, lambda s: pub.put(s.payload, attachment=s.attachment))
        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        print("ready", flush=True)
        while not stop.wait(0.5):
            pass
        sub.undeclare()
    return 0


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / CORE_TICKS


def _detections(seq: int) -> m.Detections:
    people = [person([10.0 + i, 20.0, 110.0 + i, 220.0]) for i in range(5)]
    return detections(people, seq=seq, stamp_ns=time.time_ns(), model="bench", instance="bench")


def _frame(seq: int, pixels: np.ndarray) -> m.Frame:
    return bgr_frame(pixels, seq=seq, stamp_ns=time.time_ns())


class Setup:
    """This process (the pipeline's side and the ROS subscriber), the bridge and the relay."""

    def __init__(self, tmp_dir: str):
        tmp = Path(tmp_dir)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.session = _session(listen=self.endpoint)
        self.bridge = ManagedProcess(
            "ros2",
            visionmesh(
                "ros2",
                "--cameras",
                "cam0",
                "--instance",
                "ros2-bench",
                "-e",
                self.endpoint,
                "--no-multicast-scouting",
                "--log-level",
                "warning",
            ),
            tmp,
        )
        self.relay = ManagedProcess("relay", [python(), "-m", "bench.ros2", "relay", "-e", self.endpoint], tmp)
        token = "vm/svc/bridge/ros2-bench"
        procs = [self.bridge, self.relay]
        wait_for(
            lambda: any(r.ok for r in self.session.liveliness().get(token, timeout=1)),
            30,
            0.1,
            procs=procs,
            what="the bridge",
        )
        wait_for(lambda: "ready" in self.relay.log(), 30, 0.1, procs=procs, what="the relay")
        h = wire.hash_field("jazzy", rosmsg.type_hash(rosmsg.DETECTION2D_ARRAY))
        self.det_key = wire.data_key("rmw_zenoh", 0, "/cam0/detections", rosmsg.DETECTION2D_ARRAY, h)
        h = wire.hash_field("jazzy", rosmsg.type_hash(rosmsg.IMAGE))
        self.image_key = wire.data_key("rmw_zenoh", 0, "/cam0/image_raw", rosmsg.IMAGE, h)

    def close(self) -> None:
        self.bridge.stop()
        self.relay.stop()
        self.session.close()


def _latency(setup: Setup, via: str, count: int, rate: float) -> float:
    """p50 ms from putting a Detections to receiving its conversion (or its relayed bytes)."""
    lat: list[float] = []
    done = threading.Event()
    if via == "bridge":

        def on(sample):
            msg = rosmsg.deserialize(sample.payload.to_bytes(), rosmsg.DETECTION2D_ARRAY)
            lat.append((time.time_ns() - rosmsg.stamp_ns(msg)) / 1e6)

        key_in, key_out = "vm/cam0/detections", setup.det_key
    else:

        def on(sample):
            lat.append((time.time_ns() - m.decode(sample.payload.to_bytes(), m.Detections).stamp_ns) / 1e6)

        key_in, key_out = RELAY_IN, RELAY_OUT
    sub = setup.session.declare_subscriber(key_out, on)
    pub = setup.session.declare_publisher(key_in, encoding=zenoh.Encoding(m.Detections.wire_encoding()), express=True)
    try:
        # Routes and matching settle first: one message at a time until one comes back.
        wait_for(lambda: pub.put(m.encode(_detections(0))) or lat, 10, 0.05, what="a first message through the bridge")
        lat.clear()
        for seq in range(1, count + 1):
            pub.put(m.encode(_detections(seq)))
            time.sleep(1.0 / rate)
        done.wait(0.5)
    finally:
        sub.undeclare()
        pub.undeclare()
    return statistics.median(lat) if lat else float("nan")


def _cpu_percent(setup: Setup, via: str, seconds: float, fps: float = 30.0) -> float:
    """CPU of the bridge (or the relay) while 30 fps of 640x480 bgr8 frames go through it."""
    pixels = np.random.default_rng(0).integers(0, 256, (480, 640, 3), np.uint8)
    got = []
    key_in, key_out, proc = (
        ("vm/cam0/frame", setup.image_key, setup.bridge) if via == "bridge" else (RELAY_IN, RELAY_OUT, setup.relay)
    )
    sub = setup.session.declare_subscriber(key_out, lambda s: got.append(len(s.payload)))
    pub = setup.session.declare_publisher(key_in, encoding=zenoh.Encoding(m.Frame.wire_encoding()))
    try:
        # The bridge subscribes to frames once matched: one at a time until one comes through.
        wait_for(lambda: pub.put(m.encode(_frame(0, pixels))) or got, 10, 0.1, what="a first frame through the bridge")
        cpu0, t0, n0 = _cpu_s(proc.pid), time.monotonic(), len(got)
        next_t = t0
        seq = 0
        while time.monotonic() - t0 < seconds:
            seq += 1
            pub.put(m.encode(_frame(seq, pixels)))
            next_t += 1.0 / fps
            time.sleep(max(0.0, next_t - time.monotonic()))
        time.sleep(0.2)
        cpu = (_cpu_s(proc.pid) - cpu0) / (time.monotonic() - t0)
        if len(got) - n0 < 0.8 * seq:
            raise RuntimeError(f"{via}: only {len(got) - n0} of {seq} frames came through")
    finally:
        sub.undeclare()
        pub.undeclare()
    return 100.0 * cpu


def _encode_rows(reps: int) -> list[Row]:
    pixels = np.random.default_rng(0).integers(0, 256, (480, 640, 3), np.uint8)
    frame = _frame(0, pixels)
    msg = rosmsg.image_msg(frame, "cam0_optical_frame")
    out = rosmsg.serialize(msg)
    copies = (0 if np.shares_memory(msg.data, pixels) else 1) + (
        0 if np.shares_memory(np.frombuffer(out, np.uint8), pixels) else 1
    )

    def timed(fn, n=50):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        return (time.perf_counter() - t) / n * 1e3

    values = interleaved(
        {
            "ours": lambda: timed(lambda: rosmsg.serialize(rosmsg.image_msg(frame))),
            "memcpy": lambda: timed(lambda: bytearray(frame.data)),
        },
        reps,
    )
    return [
        Row(
            "ros2",
            "pixel copies to encode a 640x480 Image",
            copies,
            target="<= 1",
            met=copies <= 1,
            note="image_msg views the frame; rosbags' CDR serialisation is the one copy",
        ),
        ratio_row(
            "ros2", "encode 640x480 bgr8 Image", values, "ours", "memcpy", "ms", anchor_name="one memcpy of the pixels"
        ),
        _encode_3d_row(timed, reps),
    ]


def _encode_3d_row(timed, reps: int) -> Row:
    """Detection3DArray against Detection2DArray for the same 20 located detections."""
    dets = _detections(0)
    dets.detections = [
        person(
            [10.0 + i, 20.0, 110.0 + i, 220.0],
            position_m=[1.0 + i, 0.5, 0.9],
            size_m=[0.5, 1.7],
            position_frame="base_link",
        )
        for i in range(20)
    ]
    q = (0.5, -0.5, 0.5, -0.5)
    values = interleaved(
        {
            "3d": lambda: timed(lambda: rosmsg.serialize(rosmsg.detections3d_msg(dets, "base_link", q)), 200),
            "2d": lambda: timed(lambda: rosmsg.serialize(rosmsg.detections_msg(dets, "cam0_optical_frame")), 200),
        },
        reps,
    )
    return ratio_row(
        "ros2",
        "encode Detection3DArray, 20 detections",
        values,
        "3d",
        "2d",
        "ms",
        note="build + CDR; the bridge adds this per frame for a camera with depth",
        anchor_name="Detection2DArray of the same",
    )


def run(quick: bool = False) -> list[Row]:
    import tempfile

    reps = 2 if quick else 5
    rows = _encode_rows(reps)
    with tempfile.TemporaryDirectory() as tmp:
        setup = Setup(tmp)
        try:
            count, rate = (100, 50.0) if quick else (300, 100.0)
            lat = interleaved(
                {
                    "bridge": lambda: _latency(setup, "bridge", count, rate),
                    "relay": lambda: _latency(setup, "relay", count, rate),
                },
                reps,
            )
            o, a = median(lat["bridge"]), median(lat["relay"])
            rows.append(
                Row(
                    "ros2",
                    f"Detections to Detection2DArray p50, {rate:g}/s",
                    o,
                    a,
                    "raw zenoh relay",
                    "ms",
                    target="<= relay + 1 ms",
                    met=o - a <= 1.0,
                    samples=lat,
                )
            )
            seconds = 3.0 if quick else 6.0
            cpu = interleaved(
                {
                    "bridge": lambda: _cpu_percent(setup, "bridge", seconds),
                    "relay": lambda: _cpu_percent(setup, "relay", seconds),
                },
                min(reps, 3),
            )
            o = median(cpu["bridge"])
            rows.append(
                Row(
                    "ros2",
                    "CPU bridging 30 fps 640x480 bgr8",
                    o,
                    median(cpu["relay"]),
                    "raw zenoh relay",
                    "% core",
                    target="<= 15 %",
                    met=o <= 15.0,
                    samples=cpu,
                    note="the bridge's process, frames subscribed because /cam0/image_raw is",
                )
            )
        finally:
            setup.close()
    return rows


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m bench.ros2", description=__doc__)
    parser.add_argument("what", choices=["relay", "run"])
    parser.add_argument("-e", "--endpoint", default="")
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    if args.what == "relay":
        sys.exit(relay_main(args.endpoint))
    from bench.__main__ import table

    print(table(run(quick=args.quick)))
