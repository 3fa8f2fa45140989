"""One side of the transport benchmark, run as its own process: ``sub`` listens, ``pub`` sends.

``raw`` is plain zenoh-python: put the frame's bytes, read them back with ``to_bytes``.
``ours`` is the project's path: a Frame Struct with the pixels as a memoryview, encoded by
msgspec, published through shared.service.declare_publisher with the FrameHeader attachment,
decoded by shared.messages and viewed as a numpy image. Raw carries its send time in an
attachment too. Both use the same publisher settings (reliable, blocking) and the
same callback subscriber, so the difference is exactly what visionmesh adds.
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import threading
import time

import numpy as np
import zenoh

from shared import messages as m
from shared.frames import frame_image
from shared.service import declare_publisher
from shared.zsession import closed_config
from tests.samples import bgr_frame

W, H = 640, 480


def config(args) -> zenoh.Config:
    if args.role == "sub":
        return closed_config(listen=[args.endpoint], shm=args.shm)
    return closed_config(connect=[args.endpoint], shm=args.shm)


def subscribe(args) -> None:
    arrivals: list[int] = []
    latencies: list[float] = []
    in_shm = [0]
    done = threading.Event()

    def on_raw(sample):
        now = time.time_ns()
        data = sample.payload.to_bytes()
        np.frombuffer(data, np.uint8).reshape(H, W, 3)
        stamp = struct.unpack("q", sample.attachment.to_bytes())[0]
        record(now, stamp, sample)

    def on_ours(sample):
        now = time.time_ns()
        frame = m.decode(sample.payload.to_bytes(), m.Frame, str(sample.encoding))
        frame_image(frame)
        record(now, frame.publish_ns, sample)

    def record(now, stamp, sample):
        arrivals.append(now)
        latencies.append((now - stamp) / 1e6)
        in_shm[0] += sample.payload.as_shm() is not None
        if len(arrivals) >= args.count:
            done.set()

    with zenoh.open(config(args)) as session:
        sub = session.declare_subscriber("bench/frame", on_raw if args.mode == "raw" else on_ours)
        print("ready", flush=True)
        done.wait(args.timeout)
        sub.undeclare()
    span = (arrivals[-1] - arrivals[0]) / 1e9 if len(arrivals) > 1 else 0.0
    print(
        json.dumps(
            {
                "received": len(arrivals),
                "msg_per_s": (len(arrivals) - 1) / span if span else 0.0,
                "p50_ms": float(np.percentile(latencies, 50)) if latencies else None,
                "in_shm": in_shm[0],
            }
        ),
        flush=True,
    )


def publish(args) -> None:
    img = np.random.default_rng(0).integers(0, 255, (H, W, 3), np.uint8)
    period = 1.0 / args.rate if args.rate else 0.0
    with zenoh.open(config(args)) as session:
        if args.mode == "raw":
            pub = session.declare_publisher(
                "bench/frame", reliability=zenoh.Reliability.RELIABLE, congestion_control=zenoh.CongestionControl.BLOCK
            )
        else:
            pub = declare_publisher(session, "bench/frame", m.Frame, lossless=True)
        time.sleep(1.0)  # let the subscriber's declaration arrive
        next_t = time.monotonic()
        for seq in range(args.count + 50):  # a margin: the first few may precede the route
            if period:
                next_t += period
                time.sleep(max(0.0, next_t - time.monotonic()))
            stamp = time.time_ns()
            if args.mode == "raw":
                pub.put(img.tobytes(), attachment=struct.pack("q", stamp))
            else:
                frame = bgr_frame(img, "bench", seq, stamp, publish_ns=stamp)
                # As the camera does: the header rides in the attachment.
                pub.put(m.encode(frame), attachment=m.encode_header(m.FrameHeader(seq, stamp)))
        time.sleep(0.5)


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("role", choices=["pub", "sub"])
    p.add_argument("--mode", choices=["raw", "ours"], required=True)
    p.add_argument("--endpoint", required=True)
    p.add_argument("--count", type=int, default=2000)
    p.add_argument("--rate", type=float, default=0.0, help="msg/s; 0: as fast as possible")
    p.add_argument("--shm", type=int, default=1)
    p.add_argument("--timeout", type=float, default=60.0)
    args = p.parse_args(argv)
    (subscribe if args.role == "sub" else publish)(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
