"""The camera through real processes, read by plain zenoh + msgspec subscribers."""

import statistics
import threading
import time

import cv2
import msgspec
import numpy as np
import pytest
import zenoh

from shared.procs import wait_for

FRAME_ENCODING = "application/msgpack;visionmesh.Frame/1"
CREDIT_ENCODING = "application/msgpack;visionmesh.Credit/1"


def test_synthetic_camera_publishes_30_fps(mesh):
    cam = mesh.start("camera", "camera", "--source", "synthetic", "--fps", "30")
    mesh.wait_ready("camera", "cam0", proc=cam)
    sub = mesh.session.declare_subscriber("vm/cam0/frame", zenoh.handlers.FifoChannel(256))
    frames = []
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0.005)
            continue
        assert str(sample.encoding) == FRAME_ENCODING
        frames.append(msgspec.msgpack.decode(sample.payload.to_bytes()))
    sub.undeclare()
    seqs = [f["seq"] for f in frames]
    assert len(frames) >= 80, len(frames)
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "seq must rise by one"
    f = frames[-1]
    image = np.frombuffer(f["data"], np.uint8).reshape(f["height"], f["width"], 3)
    assert image.shape == (480, 640, 3) and f["encoding"] == "bgr8"
    # The rate from the capture stamps: immune to how fast this test happens to read.
    span_s = (frames[-1]["stamp_ns"] - frames[0]["stamp_ns"]) / 1e9
    rate = (len(frames) - 1) / span_s
    print(f"synthetic camera: {rate:.2f} frames/s over {len(frames)} frames")
    assert 29.0 <= rate <= 31.0
    periods = np.diff([fr["stamp_ns"] for fr in frames]) / 1e6
    assert abs(statistics.median(periods) - 33.3) < 3


def write_video(path, n, size=(160, 120)):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25, size)
    for i in range(n):
        img = np.zeros((size[1], size[0], 3), np.uint8)
        cv2.putText(img, str(i), (10, 80), cv2.FONT_HERSHEY_SIMPLEX, 2, (255, 255, 255), 3)
        writer.write(img)
    writer.release()


class PlainCreditConsumer:
    """A lossless consumer written against docs/protocol.md only: zenoh + msgspec, no visionmesh."""

    def __init__(self, session, camera="cam0", name="plain-1", window=2, work_s=0.0):
        self.session, self.camera, self.name, self.window, self.work_s = session, camera, name, window, work_s
        self.received = 0
        self.stream = ""
        self.done: list[int] = []
        self.seqs: list[int] = []
        self.streams: list[str] = []
        self.credit_pub = session.declare_publisher(f"vm/{camera}/credit", encoding=zenoh.Encoding(CREDIT_ENCODING))
        # Only live consumers get frames, each on its own key.
        self.token = session.liveliness().declare_token(f"vm/svc/tool/{name}")
        self.sub = session.declare_subscriber(f"vm/{camera}/frame/{name}", zenoh.handlers.FifoChannel(64))
        self.stop = threading.Event()
        self.worker = threading.Thread(target=self.loop, daemon=True)
        self.worker.start()

    def credit(self, holding=0):
        self.credit_pub.put(
            msgspec.msgpack.encode(
                {
                    "camera_id": self.camera,
                    "consumer": self.name,
                    "free": self.window - holding,
                    "workers": self.window - 1,
                    "stream": self.stream,
                    "received": self.received,
                    "done": self.done[-16:],
                }
            )
        )

    def loop(self):
        last = 0.0
        while not self.stop.is_set():
            if time.monotonic() - last > 0.25:
                self.credit()
                last = time.monotonic()
            sample = self.sub.try_recv()
            if sample is None:
                time.sleep(0.002)
                continue
            frame = msgspec.msgpack.decode(sample.payload.to_bytes())
            if frame["assignee"] != self.name:
                continue
            if frame["stream"] != self.stream:
                self.stream, self.received = frame["stream"], 0
            self.received += 1
            time.sleep(self.work_s)
            self.seqs.append(frame["seq"])
            self.streams.append(frame["stream"])
            self.done.append(frame["seq"])
            self.credit()
            last = time.monotonic()

    def close(self):
        self.stop.set()
        self.worker.join(2)
        self.sub.undeclare()
        self.credit_pub.undeclare()
        self.token.undeclare()


def test_lossless_file_delivers_every_seq_exactly_once(mesh, tmp_path):
    video = tmp_path / "hundred.mp4"
    write_video(video, 100)
    consumer = PlainCreditConsumer(mesh.session)
    cam = mesh.start("camera", "camera", "--source", str(video), "--flow", "lossless", "--no-loop")
    # The camera ends once every frame is done, and a frame is done after the consumer has it.
    assert cam.wait(60) == 0, cam.log()
    consumer.close()
    assert consumer.seqs == list(range(100))
    assert "end of stream after 100 frames" in cam.log()


def test_live_file_loops_at_its_end(mesh, tmp_path):
    video = tmp_path / "ten.mp4"
    write_video(video, 10)
    cam = mesh.start("camera", "camera", "--source", str(video), "--fps", "50")
    mesh.wait_ready("camera", "cam0", proc=cam)

    def looped_thrice():
        counters = mesh.stats("camera", "cam0").counters
        return counters if counters.get("frames_published", 0) >= 40 and counters.get("loops", 0) >= 3 else None

    counters = wait_for(looped_thrice, 20, step=0.1)
    assert counters, (mesh.stats("camera", "cam0").counters, cam.log_tail())
    print(f"10-frame file at 50 fps: {counters.get('frames_published')} frames, {counters.get('loops')} loops")


def test_lossless_waits_for_credits_and_splits_work(mesh, tmp_path):
    video = tmp_path / "sixty.mp4"
    write_video(video, 60)
    cam = mesh.start("camera", "camera", "--source", str(video), "--flow", "lossless", "--no-loop")
    mesh.wait_ready("camera", "cam0", proc=cam)
    # Nobody gives credit: the camera says it waits, and has sent nothing (so lost nothing).
    status = wait_for(lambda: (st := mesh.stats("camera", "cam0")).info.get("waiting") == "a detector" and st, 20)
    assert status and status.counters.get("frames_published", 0) == 0, cam.log_tail()
    a = PlainCreditConsumer(mesh.session, name="a", work_s=0.01)
    b = PlainCreditConsumer(mesh.session, name="b", work_s=0.01)
    assert cam.wait(60) == 0, cam.log()
    a.close()
    b.close()
    assert sorted(a.seqs + b.seqs) == list(range(60))
    assert len(a.seqs) >= 10 and len(b.seqs) >= 10, (len(a.seqs), len(b.seqs))


@pytest.mark.parametrize("shm", [True, False])
def test_frames_travel_through_shared_memory(tmp_path, shm):
    """Zenoh's shared memory must really carry the frames between local processes."""
    from tests.harness import Proc, client_config, free_port, visionmesh

    port = free_port()
    cam = Proc(
        "camera",
        visionmesh(
            "camera",
            "--source",
            "synthetic",
            "--fps",
            "30",
            "--no-multicast-scouting",
            "-l",
            f"tcp/127.0.0.1:{port}",
            *([] if shm else ["--no-shm"]),
        ),
        tmp_path,
    )
    try:
        with zenoh.open(client_config(f"tcp/127.0.0.1:{port}")) as session:
            sub = session.declare_subscriber("vm/cam0/frame", zenoh.handlers.FifoChannel(64))
            in_shm = total = 0
            deadline = time.monotonic() + 20
            while total < 30 and time.monotonic() < deadline:
                sample = sub.try_recv()
                if sample is None:
                    time.sleep(0.01)
                    continue
                total += 1
                in_shm += sample.payload.as_shm() is not None
            sub.undeclare()
    finally:
        cam.stop()
    print(f"shm={'on' if shm else 'off'}: {in_shm}/{total} frames arrived in shared memory")
    assert total == 30
    assert (in_shm >= 27) if shm else (in_shm == 0)


def test_lossless_looping_file_sends_each_run_whole_then_the_next(mesh, tmp_path):
    """A looping source in lossless flow: every frame of a run is done before the next run (a new
    stream, seqs from 0) starts."""
    video = tmp_path / "twelve.mp4"
    write_video(video, 12)
    consumer = PlainCreditConsumer(mesh.session)
    cam = mesh.start("camera", "camera", "--source", str(video), "--flow", "lossless", "--loop", "--max-frames", "36")
    try:
        assert cam.wait(60) == 0, cam.log()
    finally:
        consumer.close()
    assert consumer.seqs == list(range(12)) * 3, consumer.seqs
    assert len(set(consumer.streams)) == 3
