"""A lossless `visionmesh up` run of the demo video watched by the test's own Zenoh session.

The test's session listens on a free port and the tracker is told to connect to it, so its
subscribers exist before the first frame: it records every Tracks seq and every event exactly
as they come off the wire, duplicates included, independently of the monitor.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import msgspec
import psutil
import zenoh

from shared import messages as m
from shared.procs import wait_for
from shared.settings import HANDED_ENV
from shared.zsession import closed_config
from tests.harness import Proc, free_port, visionmesh

VIDEO = "videos/one-by-one-person-detection.mp4"
PERSONS = 6
"""The video's own description (../shared/README.md): six people walk in one at a time."""


def frame_count(path: Path) -> int:
    """The video's frames, counted by decoding it (an independent reference, not the product)."""
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.grab():
        n += 1
    cap.release()
    return n


@dataclass
class Recorder:
    """Everything published on the tracks and events keys, as it arrived."""

    tracks: list[tuple[int, str, bytes]] = field(default_factory=list)
    events: list[m.TrackEvent] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_tracks(self, sample: zenoh.Sample) -> None:
        msg = m.decode(sample.payload.to_bytes(), m.Tracks)
        # What must be identical when a seq is published again: the tracks themselves.
        content = msgspec.msgpack.encode([msg.stamp_ns, msg.stream, msg.tracks])
        with self.lock:
            self.tracks.append((msg.seq, msg.stream, content))

    def on_event(self, sample: zenoh.Sample) -> None:
        event = m.decode(sample.payload.to_bytes(), m.TrackEvent)
        with self.lock:
            self.events.append(event)

    def distinct_seqs(self) -> int:
        with self.lock:
            return len({seq for seq, _, _ in self.tracks})


def handed_settings(proc: psutil.Process) -> dict:
    """The settings ``up`` handed a child in its environment ({} for one started with flags)."""
    handed = proc.environ().get(HANDED_ENV)
    try:
        return json.loads(handed)["settings"] if handed else {}
    except (ValueError, KeyError, TypeError):
        return {}


def instance_of(proc: psutil.Process) -> str | None:
    """The ``--instance`` a child of ``up`` runs as: from its flags, or from the settings object
    ``up`` hands it in its environment (``VISIONMESH_SETTINGS_OBJECT``)."""
    cmd = proc.cmdline()
    if "--instance" in cmd:
        return cmd[cmd.index("--instance") + 1]
    instance = handed_settings(proc).get("instance")
    return instance if isinstance(instance, str) else None


def child(up: Proc, instance: str) -> psutil.Process | None:
    try:
        children = psutil.Process(up.pid).children()
    except psutil.NoSuchProcess:
        return None
    for c in children:
        try:
            if instance_of(c) == instance:
                return c
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
    return None


def kill_together(up: Proc, instances: list[str], after_kill: Callable[[list[dict]], None] | None = None) -> None:
    """kill -9 every child in ``instances`` at once (one after the other, no wait between), call
    ``after_kill`` with the settings each was handed (before their replacements start), then wait
    for each one's replacement (a new pid under the same instance)."""
    victims = [child(up, instance) for instance in instances]
    alive: list[psutil.Process] = []
    for instance, victim in zip(instances, victims):
        assert victim is not None, f"no child {instance}"
        alive.append(victim)
    settings = [handed_settings(v) for v in alive]  # read while they still run
    for victim in alive:
        victim.kill()
    if after_kill is not None:
        after_kill(settings)
    for instance, victim in zip(instances, alive):

        def replaced(instance=instance, pid=victim.pid) -> bool:
            c = child(up, instance)
            return c is not None and c.pid != pid

        assert wait_for(replaced, 60), up.log()[-3000:]


def demo_up(shared_data: Path, *extra: str) -> list[str]:
    """``visionmesh up`` on the demo video, lossless and finite, quiet, on a free port."""
    return visionmesh(
        "up",
        "--source",
        str(shared_data / VIDEO),
        "--assets",
        str(shared_data),
        "--flow",
        "lossless",
        "--no-loop",
        "--http",
        "",
        "--quiet",
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        *extra,
    )


@dataclass
class Run:
    code: int
    summary: dict
    recorder: Recorder
    log: str
    kills: list[tuple[str, int]]


def lossless_run(
    shared_data: Path,
    tmp_path: Path,
    kills: Sequence[tuple[str, int]] = (),
    extra: tuple[str, ...] = (),
    timeout: float = 300.0,
    env: dict | None = None,
    after_kill: Callable[[list[dict]], None] | None = None,
) -> Run:
    """Run the demo lossless; kill -9 ``instance`` once ``n`` distinct seqs are tracked, for
    each ``(instance, n)`` in turn (waiting for its replacement in between). ``instance`` may name
    several children joined by ``+`` (``"cam0+tracker"``): they are killed together.
    ``after_kill(settings)`` runs right after each kill, before the replacements start."""
    port = free_port()
    conf = closed_config(listen=[f"tcp/127.0.0.1:{port}"])
    recorder = Recorder()
    summary_path = tmp_path / "summary.json"
    done_kills = []
    with zenoh.open(conf) as session:
        subs = [
            session.declare_subscriber("vm/cam0/tracks", recorder.on_tracks),
            session.declare_subscriber("vm/cam0/events", recorder.on_event),
        ]
        up = Proc(
            "up",
            demo_up(
                shared_data,
                "--summary-json",
                str(summary_path),
                "--log-level",
                "warning",
                "--tracker-args",
                f"-e tcp/127.0.0.1:{port}",
                *extra,
            ),
            tmp_path,
            env,
        )
        try:
            for instances, at in kills:
                assert wait_for(lambda: recorder.distinct_seqs() >= at, 180), up.log()[-3000:]
                kill_together(up, instances.split("+"), after_kill)
                done_kills.append((instances, recorder.distinct_seqs()))
            code = up.popen.wait(timeout=timeout)
        finally:
            up.stop()
            for sub in subs:
                sub.undeclare()
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    return Run(code, summary, recorder, up.log(), done_kills)


def check_exactly_once(run: Run, frames: int) -> None:
    """Every frame tracked once, every confirmed object one new and one end, event ids without
    gaps; a seq or an event sent twice (a restart catching up) carries the same content."""
    assert run.code == 0, run.log[-4000:]
    cam = run.summary["cameras"]["cam0"]
    assert (cam["frames_in"], cam["frames_detected"], cam["frames_tracked"]) == (frames, frames, frames), cam
    assert cam["unique"].get("person") == PERSONS, cam["unique"]
    by_seq: dict[int, bytes] = {}
    for seq, _, content in run.recorder.tracks:
        assert by_seq.setdefault(seq, content) == content, f"seq {seq} published twice, differently"
    assert sorted(by_seq) == list(range(frames)), "tracks missing for some frames"
    events: dict[tuple[str, int], m.TrackEvent] = {}
    for ev in run.recorder.events:
        key = (ev.tracker, ev.event_id)
        first = events.setdefault(key, ev)
        same = ("kind", "track_id", "label", "seq", "first_seen_ns", "last_seen_ns", "frames_seen", "best_seq")
        assert all(getattr(first, f) == getattr(ev, f) for f in same), f"event {key} sent twice, differently"
    assert len({t for t, _ in events}) == 1, "one tracker run across restarts"
    ids = sorted(i for _, i in events)
    assert ids == list(range(len(ids))), "event ids have gaps"
    kinds: dict[int, list[str]] = {}
    for ev in sorted(events.values(), key=lambda e: e.event_id):
        kinds.setdefault(ev.track_id, []).append(ev.kind)
    for track_id, seen in kinds.items():
        assert seen.count("new") == 1 and seen.count("end") == 1, (track_id, seen)
        assert seen[0] == "new" and seen[-1] == "end", (track_id, seen)
