"""#27 with lossless resume: a lossless camera killed with -9 and restarted resumes its run from
the saved watermark (services/camera/lossless.py), and every frame it sends again has the stamp
it had before: a TUM folder's own timestamps, a video's stream timestamps after the saved run
start. A consumer and a tracker written here against docs/protocol.md (credits, Acks)."""

from __future__ import annotations

import threading
import time

import msgspec
import pytest
import zenoh

from shared import messages as m
from shared.procs import wait_for
from tests.camera.test_media_time import exact_ns, stamps_from, tum_folder
from tests.integration.test_camera import write_video

FRAMES = 30


class ConsumerAndTracker:
    """Takes the frames assigned to it (credits), and acknowledges them as a tracker would:
    ``retired_below`` is the first seq it has not had."""

    def __init__(self, session, name="plain-1"):
        self.session, self.name = session, name
        self.stamps: dict[int, set[int]] = {}
        self.stream = ""
        self.done: list[int] = []
        self.lock = threading.Lock()
        self.credit_pub = session.declare_publisher("vm/cam0/credit", encoding=zenoh.Encoding(m.Credit.wire_encoding()))
        self.ack_pub = session.declare_publisher("vm/cam0/ack", encoding=zenoh.Encoding(m.Ack.wire_encoding()))
        self.tokens = [
            session.liveliness().declare_token(f"vm/svc/tool/{name}"),
            session.liveliness().declare_token("vm/svc/tracker/fake"),
        ]
        self.sub = session.declare_subscriber(f"vm/cam0/frame/{name}", self._on_frame)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _on_frame(self, sample):
        frame = m.decode(sample.payload.to_bytes(), m.Frame)
        with self.lock:
            self.stream = frame.stream
            self.stamps.setdefault(frame.seq, set()).add(frame.stamp_ns)
            self.done.append(frame.seq)

    def retired_below(self) -> int:
        with self.lock:
            n = 0
            while n in self.stamps:
                n += 1
            return n

    def _loop(self):
        while not self.stop.wait(0.1):
            with self.lock:
                stream, done = self.stream, self.done[-16:]
            credit = {"camera_id": "cam0", "consumer": self.name, "free": 2, "workers": 1, "stream": stream}
            self.credit_pub.put(msgspec.msgpack.encode({**credit, "received": len(self.done), "done": done}))
            if stream:
                below = self.retired_below()
                ack = m.Ack(
                    camera_id="cam0",
                    stream=stream,
                    tracker_run="fake-1",
                    retired_below=below,
                    applied_below=below,
                    ended=below >= FRAMES,
                )
                self.ack_pub.put(m.encode(ack))

    def close(self):
        self.stop.set()
        self.thread.join(2)
        self.sub.undeclare()
        for token in self.tokens:
            token.undeclare()


@pytest.mark.parametrize("kind", ["tum", "video"])
def test_a_resumed_lossless_run_keeps_every_frames_stamp(mesh, tmp_path, kind):
    if kind == "tum":
        stamps = stamps_from("1305031102.175304", FRAMES, "0.05")
        source = tum_folder(tmp_path / "seq", stamps, listed=True)
        expected = {i: exact_ns(s) for i, s in enumerate(stamps)}
    else:
        source = tmp_path / "clip.mp4"
        write_video(source, FRAMES)  # 25 fps: stream timestamps 40 ms apart
        expected = None
    argv = ("camera", "--source", str(source), "--flow", "lossless", "--no-loop", "--fps", "10")
    argv += ("--state-dir", str(tmp_path / "state"))
    env = {"VISIONMESH_CLOCK_FILE": str(tmp_path / "clock.json")}
    peer = ConsumerAndTracker(mesh.session)
    try:
        cam = mesh.start("camera", *argv, env=env)
        wait_for(lambda: peer.retired_below() >= 10, 60, procs=[cam], what="ten frames retired")
        time.sleep(0.3)  # let the camera save its watermark: an Ack goes out every 0.1 s
        cam.kill9()
        before = dict(peer.stamps)
        again = mesh.start("camera", *argv, env=env)
        assert again.wait(120) == 0, again.log()[-3000:]
        assert "resuming run" in again.log()
    finally:
        peer.close()
    assert sorted(peer.stamps) == list(range(FRAMES))
    assert all(len(s) == 1 for s in peer.stamps.values()), {q: s for q, s in peer.stamps.items() if len(s) > 1}
    got = {seq: next(iter(s)) for seq, s in peer.stamps.items()}
    assert all(got[q] in before[q] for q in before)  # what was sent again has its first stamp
    if expected is not None:
        assert got == expected
    else:
        first = got[0]
        assert all(got[q] - first == q * 40_000_000 for q in got), got  # the file's own pts
