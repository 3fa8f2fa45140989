"""A finite lossless ``visionmesh up`` run watched from outside: ``visionmesh record`` and a
subscriber of the test both connect to up's door (``--listen``) before the camera starts."""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from shared import messages as m
from shared.procs import wait_for
from tests.harness import Proc, client_config, free_port, visionmesh
from tests.helpers_up import LOSSLESS_ONCE, QUIET, start_up

VIDEO = "videos/one-by-one-person-detection.mp4"
CAMERA_ARGS = "--start-frame 300 --end-frame 360"
"""60 frames of the demo video in which a person walks in: tracks to compare."""


class Inbox:
    """Decoded messages of one key expression, in arrival order."""

    def __init__(self, session: zenoh.Session, key: str, msg_type):
        self.items: list = []
        self.lock = threading.Lock()
        self.msg_type = msg_type
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        msg = m.decode(sample.payload.to_bytes(), self.msg_type, str(sample.encoding))
        with self.lock:
            self.items.append(msg)

    def wait_for(self, count: int, timeout: float) -> list:
        """The messages once there are ``count`` of them, or those there are after ``timeout``."""
        wait_for(lambda: len(self.items) >= count, timeout)
        with self.lock:
            return list(self.items)


@dataclass
class Run:
    summary: dict
    tracks: list[m.Tracks]
    detections: list[m.Detections]
    logs: dict = field(default_factory=dict)


def lossless_up(
    tmp: Path,
    shared_data: Path,
    source: str,
    camera_args: str = "",
    record_to: Path | None = None,
    record_args: tuple[str, ...] = (),
    also_record: dict[Path, tuple[str, ...]] | None = None,
) -> Run:
    """``also_record``: more recorders, {file: their flags}, started and stopped with the first."""
    tmp.mkdir(parents=True, exist_ok=True)
    door = f"tcp/127.0.0.1:{free_port()}"
    summary = tmp / "summary.json"
    wanted = ({record_to: record_args} if record_to is not None else {}) | (also_record or {})
    recorders = [
        Proc(
            f"record-{i}",
            visionmesh("record", str(out), *args, "-e", door, "--no-multicast-scouting", "--log-level", "warning"),
            tmp,
        )
        for i, (out, args) in enumerate(wanted.items())
    ]
    session = zenoh.open(client_config(door, "peer"))
    try:
        tracks = Inbox(session, "vm/*/tracks", m.Tracks)
        detections = Inbox(session, "vm/*/detections", m.Detections)
        up = start_up(
            tmp,
            *LOSSLESS_ONCE,
            "--source",
            source,
            "--assets",
            str(shared_data),
            "--listen",
            door,
            "--http",
            "",
            "--summary-json",
            str(summary),
            *QUIET,
            "--camera-args",
            camera_args,
        )
        try:
            code = up.wait(150)
        finally:
            up.stop()
        assert code == 0, up.log()[-4000:]
        cam = json.loads(summary.read_text())["cameras"]["cam0"]
        frames = cam["frames_in"]
        got_tracks = tracks.wait_for(frames, 10)
        got_dets = detections.wait_for(frames, 10)
    finally:
        session.close()
        for recorder in recorders:
            assert recorder.stop(10) == 0, recorder.log()[-3000:]
    logs = {r.name: r.log() for r in recorders}
    return Run(cam, sorted(got_tracks, key=lambda t: t.seq), sorted(got_dets, key=lambda d: d.seq), logs)


def track_rows(tracks: list[m.Tracks]) -> list[tuple]:
    """What a tracker run decided, frame by frame, without run ids and wall-clock times."""
    return [
        (
            t.seq,
            t.stamp_ns,
            [
                (
                    x.track_id,
                    x.label,
                    x.state,
                    x.hits,
                    round(x.score, 6),
                    [round(v, 4) for v in x.box],
                    round(x.age_s, 6),
                )
                for x in t.tracks
            ],
        )
        for t in tracks
    ]
