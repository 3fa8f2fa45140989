"""Zones on the demo video, lossless, in two layouts (#30): the same zone events (kinds, track
ids, seqs) and the same counts through ``visionmesh up`` and through the services started one
by one with two detector replicas, from one settings file that declares the zones once.

The video (768x432) shows people walking into the room one by one; a vertical line across the
room and a zone over its middle third. What must hold comes from the lossless guarantee
(tracks depend on the source alone) and from the events themselves: each line count is the
number of crossings in that direction, each zone's entered count its enter events, and every
object that entered has exited by the end of the run.
"""

from __future__ import annotations

import threading
from collections import Counter
from pathlib import Path

import pytest
import zenoh

from shared import messages as m
from shared.keys import Keys
from shared.procs import free_port, wait_for
from shared.zsession import closed_config
from tests.harness import Proc
from tests.reliability.lossless_run import VIDEO, demo_up

FRAMES = 700
"""Enough of the video for several people to come in (it has 1394 frames at 10 fps)."""
SETTINGS = """
[[zones]]
name = "middle"
camera = "cam0"
polygon = [[256, 0], [512, 0], [512, 432], [256, 432]]
inertia_s = 0.3

[[lines]]
name = "across"
camera = "cam0"
start = [384, 0]
end = [384, 432]
hysteresis = 6
"""
KEYS = Keys("vm")


class Watch:
    """Zone events, object events and the tracker's last Status, as they arrive."""

    def __init__(self, session: zenoh.Session):
        self.lock = threading.Lock()
        self.zones: list[m.ZoneEvent] = []
        self.events: list[m.TrackEvent] = []
        self.status: m.Status | None = None
        self.subs = [
            session.declare_subscriber(KEYS.zones("cam0"), self._on(m.ZoneEvent, self.zones)),
            session.declare_subscriber(KEYS.events("cam0"), self._on(m.TrackEvent, self.events)),
            session.declare_subscriber(KEYS.status("tracker"), self._on_status),
        ]

    def _on(self, cls, into: list):
        def take(sample: zenoh.Sample) -> None:
            msg = m.decode(sample.payload.to_bytes(), cls)
            with self.lock:
                into.append(msg)

        return take

    def _on_status(self, sample: zenoh.Sample) -> None:
        status = m.decode(sample.payload.to_bytes(), m.Status)
        with self.lock:
            self.status = status

    def ended(self) -> bool:
        """Every object that was announced has ended (the run's end flushed the tracks)."""
        with self.lock:
            kinds = Counter(e.kind for e in self.events)
            return kinds["new"] > 0 and kinds["new"] == kinds["end"]

    def result(self) -> tuple[list[tuple], dict[str, float]]:
        with self.lock:
            keyed = sorted({(e.seq, e.kind, e.zone, e.direction, e.track_id, e.label) for e in self.zones})
            status = self.status
        assert status is not None, "no tracker Status"
        counts: dict[str, float] = {k: v for k, v in status.counters.items() if k.startswith(("zone.", "line."))}
        counts.update({k: v for k, v in status.gauges.items() if k.startswith("zone.")})
        return keyed, counts

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()


def _up_layout(shared_data: Path, settings: Path, tmp: Path) -> tuple[list[tuple], dict[str, float]]:
    port = free_port()
    with zenoh.open(closed_config(listen=[f"tcp/127.0.0.1:{port}"])) as session:
        watch = Watch(session)
        up = Proc(
            "up",
            demo_up(
                shared_data,
                "--settings",
                str(settings),
                "--log-level",
                "warning",
                "--tracker-args",
                f"-e tcp/127.0.0.1:{port}",
                "--camera-args",
                f"--end-frame {FRAMES}",
            ),
            tmp,
        )
        try:
            code = up.popen.wait(timeout=400)
        finally:
            up.stop()
        assert code == 0, up.log()[-3000:]
        assert wait_for(watch.ended, 20, 0.2), "not every object ended"
        result = watch.result()
        watch.close()
    return result


def _one_by_one_layout(mesh, yolox_model: Path, shared_data: Path, settings: Path) -> tuple[list[tuple], dict]:
    watch = Watch(mesh.session)
    try:
        mesh.start("tracker", "tracker", "--flow", "lossless", "--settings", str(settings))
        for i in range(2):
            mesh.start(f"detector-{i}", "detector", "--model", str(yolox_model), "--flow", "lossless")
        mesh.wait_ready("tracker", "*", timeout=120)
        wait_for(lambda: len(mesh.live_tokens("detector")) >= 2, 120, 0.2, what="two detector replicas")
        mesh.start(
            "cam0",
            "camera",
            "--source",
            str(shared_data / VIDEO),
            "--flow",
            "lossless",
            "--no-loop",
            "--retire-on",
            "tracker",
            "--end-frame",
            str(FRAMES),
        )
        wait_for(
            lambda: watch.ended() and watch.status is not None and watch.status.counters.get("tracked.cam0") == FRAMES,
            400,
            0.5,
            what="the run's end",
        )
        wait_for(lambda: mesh.stats("tracker", "*").counters.get("events_end", 0) > 0, 20, 0.5)
        return watch.result()
    finally:
        watch.close()


@pytest.mark.timeout(900)
def test_zone_events_and_counts_are_the_same_in_two_layouts(shared_data, mesh, yolox_model, tmp_path):
    settings = tmp_path / "vm.toml"
    settings.write_text(SETTINGS)
    events_up, counts_up = _up_layout(shared_data, settings, tmp_path)

    kinds = Counter(e[1] for e in events_up)
    assert kinds["cross"] >= 1 and kinds["enter"] >= 1, events_up
    assert kinds["enter"] == kinds["exit"], events_up  # the run's end: nobody is left inside
    for direction in ("in", "out"):
        crossings = sum(1 for e in events_up if e[1] == "cross" and e[3] == direction)
        assert counts_up.get(f"line.across.{direction}.person", 0) == crossings, counts_up
    assert counts_up.get("zone.middle.entered.person") == kinds["enter"], counts_up
    assert counts_up.get("zone.middle.occupancy.person", 0.0) == 0.0, counts_up
    assert len({(e[4], e[1], e[3]) for e in events_up if e[1] == "cross"}) == kinds["cross"]  # once per direction

    events_mesh, counts_mesh = _one_by_one_layout(mesh, yolox_model, shared_data, settings)
    assert events_mesh == events_up
    assert counts_mesh == counts_up
