"""Two recorded RGB-D cameras and people handed over between them, through real processes and
the real model (#27): exactly the true number of people, one new and one end per person, up
exits 0, and the same fused events in two layouts.

The recordings are TUM folders written here (tests/fusion/handover_scene.py) from real person
crops at known positions; their timestamps are media time (2011), not the wall clock. Layout 1
is ``visionmesh up`` with both cameras from one settings file. Layout 2 is the services started
one by one, two detector replicas, and camB started only once camA has sent frames: the tracker
must fuse on the folders' own clock, in media-time order, to give the same events. Both layouts
name the cameras to the tracker (``--fusion-cameras``): its start wait then lasts until each has
sent, however much later one starts.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest

from shared.procs import free_port, wait_for
from tests.fusion import handover_scene as hs
from tests.helpers_up import QUIET, start_up

FRAMES = int(hs.DURATION_S * hs.FPS)


@pytest.fixture(scope="module")
def recordings(shared_data, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("handover")
    folders = {cam: root / cam for cam in hs.CAMERAS}
    for cam, folder in folders.items():
        assert hs.write_tum(folder, shared_data / "images", cam) == FRAMES
    return folders


def _events(path: Path) -> list[tuple]:
    """The fused events of an events log, each as what must not depend on the layout."""
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    keyed = [(r["kind"], r["object_id"], r["camera_id"], r["track_id"], r["seq"], tuple(r["cameras"])) for r in records]
    return sorted(keyed, key=lambda e: (e[4], e[2], e[0], e[3]))


def _check_run(summary: dict, events: list[tuple]) -> None:
    for cam in hs.CAMERAS:
        c = summary["cameras"][cam]
        assert (c["frames_in"], c["frames_tracked"]) == (FRAMES, FRAMES), c
        assert not any(c["lost"].values()), c
    assert summary["unique"] == {"person": hs.PEOPLE}, summary
    assert summary["objects"] == {"new": hs.PEOPLE, "end": hs.PEOPLE, "without_end": 0}, summary
    kinds = Counter(e[0] for e in events)
    assert (kinds["new"], kinds["end"]) == (hs.PEOPLE, hs.PEOPLE), events
    assert len({e[1] for e in events}) == hs.PEOPLE, events
    both = {e[1] for e in events if len(e[5]) == 2}
    assert len(both) == hs.PEOPLE, events  # each walker was one object of both cameras


def _up_layout(recordings, shared_data, tmp: Path) -> tuple[dict, list[tuple]]:
    settings = tmp / "vm.toml"
    settings.write_text(hs.settings_toml(recordings))
    summary, events = tmp / "summary.json", tmp / "events.jsonl"
    up = start_up(
        tmp,
        "--settings",
        str(settings),
        "--flow",
        "lossless",
        "--no-loop",
        "--fps",
        "20",
        "--classes",
        "person",
        "--assets",
        str(shared_data),
        "--summary-json",
        str(summary),
        "--events-log",
        str(events),
        "--http",
        f"127.0.0.1:{free_port()}",
        "--tracker-args",
        f"--fusion-cameras {','.join(hs.CAMERAS)}",
        *QUIET,
    )
    try:
        code = up.wait(300)
    finally:
        up.stop()
    assert code == 0, up.log()[-4000:]
    return json.loads(summary.read_text()), _events(events)


def _one_by_one_layout(recordings, mesh, yolox_model, tmp: Path) -> tuple[dict, list[tuple]]:
    summary, events = tmp / "summary.json", tmp / "events.jsonl"
    monitor = mesh.start(
        "monitor",
        "monitor",
        "--summary-json",
        str(summary),
        "--events-log",
        str(events),
        "--exit-at-end",
        "--no-dashboard",
        "--stats-log-s",
        "0",
    )
    mesh.start("tracker", "tracker", "--flow", "lossless", "--fusion-cameras", ",".join(hs.CAMERAS))
    for i in range(2):
        mesh.start(
            f"detector-{i}", "detector", "--model", str(yolox_model), "--classes", "person", "--flow", "lossless"
        )
    for service in ("monitor", "tracker"):
        mesh.wait_ready(service, "*", timeout=120)
    wait_for(lambda: len(mesh.live_tokens("detector")) >= 2, 120, 0.2, what="two detector replicas")

    def camera(cam: str):
        info = json.dumps(hs.CAMERAS[cam])
        return mesh.start(
            cam,
            "camera",
            "--camera-id",
            cam,
            "--source",
            str(recordings[cam]),
            "--flow",
            "lossless",
            "--no-loop",
            "--fps",
            "20",
            "--retire-on",
            "tracker",
            "--camera-info",
            info,
            "--extrinsics",
            hs.extrinsics_text(cam),
            "--base-frame",
            "base_link",
        )

    camera("camB")  # camB first this time, camA a while later
    mesh.wait_ready("camera", "camB", timeout=60)
    wait_for(
        lambda: mesh.stats("camera", "camB").counters.get("frames_published", 0) >= 10, 120, 0.2, what="camB running"
    )
    camera("camA")
    wait_for(lambda: summary.exists() and not monitor.alive(), 300, 0.5, what="the monitor's summary")
    return json.loads(summary.read_text()), _events(events)


def test_handovers_count_each_person_once_in_two_layouts(recordings, shared_data, mesh, yolox_model, tmp_path):
    (tmp_path / "up").mkdir()
    (tmp_path / "mesh").mkdir()
    summary_up, events_up = _up_layout(recordings, shared_data, tmp_path / "up")
    _check_run(summary_up, events_up)
    summary_mesh, events_mesh = _one_by_one_layout(recordings, mesh, yolox_model, tmp_path / "mesh")
    _check_run(summary_mesh, events_mesh)
    assert events_mesh == events_up
