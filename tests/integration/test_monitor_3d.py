"""The monitor's 3D view through real processes: two synthetic RGB-D cameras with extrinsics
(``--source synthetic-rgbd:SCENE.json``) → detector (real model) → tracker → monitor. /api/stats
carries each camera's pose and its tracks' positions and ranges, checked against the scene's
truth (tests/depth/scene.py, poses built with scipy); the page's top-down plot, in headless
Chromium, puts the cameras and the objects (each drawn once) where they are."""

from __future__ import annotations

import json
import re

import numpy as np

from shared.procs import wait_for
from tests.depth.scene import CAMERAS, PEOPLE_BASE, camera_rotation, write_scene_json
from tests.harness import free_port
from tests.integration.test_monitor_http import get
from tests.integration.test_monitor_page import ARTIFACTS, browse, chromium

PEOPLE = 2  # the two crops the model scores above the tracker's new-track threshold
TOLERANCE_M = 0.10  # model boxes are a few pixels off the outline: 10 cm at 3-4 m (as test_depth_pipeline)


def _settled(stats: dict) -> dict | None:
    """The cameras once each has its pose and a range for every person, and every person is one
    cross-camera object."""
    cams = stats.get("cameras", {})
    if not all(c in cams and cams[c].get("pose") for c in CAMERAS):
        return None
    for c in CAMERAS:
        tracked = [t for t in cams[c]["tracks_3d"] if t["state"] == "tracked" and t["distance_m"] is not None]
        if len(tracked) != PEOPLE or min(t["object_id"] for t in tracked) < 0:
            return None
    objects = [{t["object_id"] for t in cams[c]["tracks_3d"]} for c in CAMERAS]
    return cams if objects[0] == objects[1] else None


def _stats(url: str) -> dict:
    try:
        return json.loads(get(url + "api/stats")[1])
    except (OSError, ValueError):  # the monitor is not serving yet
        return {}


def _nearest(position) -> tuple[int, float]:
    errors = np.linalg.norm(np.array(PEOPLE_BASE[:PEOPLE]) - position, axis=1)
    return int(errors.argmin()), float(errors.min())


def test_stats_and_top_down_plot_show_cameras_and_tracks(mesh, shared_data, yolox_model, tmp_path):
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    mesh.start("monitor", "monitor", "--http", f"127.0.0.1:{port}", "--no-dashboard")
    for cam in CAMERAS:
        scene = write_scene_json(tmp_path / f"{cam}.json", shared_data / "images", cam, people=PEOPLE)
        mesh.start(
            cam, "camera", "--camera-id", cam, "--source", f"synthetic-rgbd:{scene}", "--fps", "4", "--flow", "lossless"
        )
    mesh.start("detector", "detector", "--model", str(yolox_model), "--classes", "person", "--flow", "lossless")
    mesh.start("tracker", "tracker", "--no-thumbnails", "--flow", "lossless")
    located = "both cameras' poses and every person located"
    cams = wait_for(lambda: _settled(_stats(url)), 60, step=0.2, what=located)

    by_person: dict[int, set] = {}
    measured: dict[int, list] = {}  # object id -> its positions, one per camera
    for cam, (position, yaw) in CAMERAS.items():
        pose, rotation = cams[cam]["pose"], camera_rotation(yaw)
        assert (pose["base_frame_id"], pose["frame_id"]) == ("base_link", f"{cam}_optical_frame")
        np.testing.assert_allclose(pose["position_m"], position, atol=1e-3)
        np.testing.assert_allclose(pose["axis"], rotation.apply([0, 0, 1]), atol=1e-5)
        q = np.array(pose["quaternion"])
        assert min(np.abs(q - rotation.as_quat()).max(), np.abs(q + rotation.as_quat()).max()) < 1e-5
        for t in cams[cam]["tracks_3d"]:
            person, error = _nearest(t["position_m"])
            truth_range = float(np.linalg.norm(np.array(PEOPLE_BASE[person]) - position))
            print(
                f"{cam} #{t['track_id']} object {t['object_id']}: error {error:.3f} m,"
                f" range {t['distance_m']:.3f} m (truth {truth_range:.3f})"
            )
            assert t["position_frame"] == "base_link" and error < TOLERANCE_M, t
            assert abs(t["distance_m"] - truth_range) < TOLERANCE_M, t
            assert t["trail_m"] and t["trail_m"][-1] == t["position_m"]
            by_person.setdefault(person, set()).add(t["object_id"])
            measured.setdefault(t["object_id"], []).append(t["position_m"])
    assert sorted(by_person) == list(range(PEOPLE)) and all(len(ids) == 1 for ids in by_person.values())

    chromium()  # skips, saying why, where there is none
    dom = browse(url, tmp_path / "profile", "--virtual-time-budget=4000", "--dump-dom")
    plots = re.findall(r'<svg class="topdown"[^>]*data-frame="([^"]+)"', dom)
    assert plots == ["base_link"], dom[:3000]
    assert '<section id="space-section">' in dom and "<td>base_link</td>" in dom  # shown, with the table
    plot = dom[dom.index('<svg class="topdown"') :]
    plot = plot[: plot.index("</svg>")]
    drawn = {}  # name -> (pixel x, pixel y, metres x, metres y)
    for cam, (position, yaw) in CAMERAS.items():
        line = re.search(
            rf'<g class="camera" data-camera="{cam}">.*?<line x1="([-\d.]+)" y1="([-\d.]+)"'
            rf' x2="([-\d.]+)" y2="([-\d.]+)"',
            plot,
        )
        assert line, plot[:2000]
        x1, y1, x2, y2 = map(float, line.groups())
        axis = camera_rotation(yaw).apply([0, 0, 1])[:2]
        drawn_axis = np.array([x2 - x1, y1 - y2])  # SVG y grows downwards; the plot's y is up
        np.testing.assert_allclose(drawn_axis / np.linalg.norm(drawn_axis), axis / np.linalg.norm(axis), atol=0.01)
        drawn[cam] = (x1, y1, *position[:2])
    objects = re.findall(
        r'<g class="track" data-object="object (\d+)" data-cameras="([^"]+)">.*?'
        r'<circle cx="([-\d.]+)" cy="([-\d.]+)"',
        plot,
    )
    assert len(objects) == PEOPLE, plot  # each person once, though both cameras see it
    for object_id, cameras, cx, cy in objects:
        assert sorted(cameras.split(",")) == sorted(CAMERAS)
        # Where the monitor said it was (the mean of the cameras' positions): the page draws that.
        drawn[f"object {object_id}"] = (float(cx), float(cy), *np.mean(measured[int(object_id)], axis=0)[:2])
    # One scale on both axes, x to the right and y up: pixel distances over metric ones agree.
    names = sorted(drawn)
    scales = []
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            (pa, qa, xa, ya), (pb, qb, xb, yb) = drawn[a], drawn[b]
            scales.append(np.hypot(pb - pa, qb - qa) / np.hypot(xb - xa, yb - ya))
            if abs(xb - xa) > 0.3:
                assert np.sign(pb - pa) == np.sign(xb - xa), (a, b)
            if abs(yb - ya) > 0.3:
                assert np.sign(qa - qb) == np.sign(yb - ya), (a, b)
    print("pixels per metre:", [round(s, 1) for s in scales])
    assert max(scales) / min(scales) < 1.05, scales  # the page polled a little later: a few cm of jitter

    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "monitor_topdown.png"
    browse(url, tmp_path / "profile2", "--virtual-time-budget=4000", "--window-size=1280,1400", f"--screenshot={shot}")
    assert shot.stat().st_size > 10_000
    print(f"screenshot kept at {shot}")


class _Snapshot:
    """What the web server needs of a monitor, serving a fixed snapshot: the page on its own."""

    def __init__(self, cameras: dict):
        self.cameras = cameras

    def snapshot(self) -> dict:
        return {"stamp_ns": 0, "cameras": self.cameras, "services": []}

    def recent_events(self) -> list:
        return []

    def latest_jpeg(self, _camera: str):
        return None


def test_a_camera_without_extrinsics_gets_a_plot_of_its_optical_frame(tmp_path):
    """Seen from above, the optical frame's forward (z) is the plot's x and its left (-x) the
    plot's y, the camera at the origin looking along x."""
    from services.monitor.web import WebServer

    chromium()
    pose = {
        "frame_id": "cam0_optical_frame",
        "base_frame_id": "",
        "position_m": None,
        "quaternion": None,
        "axis": None,
        "hfov_deg": 60.0,
    }
    track = {
        "track_id": 4,
        "label": "person",
        "score": 0.9,
        "state": "tracked",
        "object_id": -1,
        "position_m": [1.0, 0.2, 4.0],
        "position_frame": "cam0_optical_frame",
        "distance_m": 4.13,
        "size_m": None,
        "velocity_m": None,
        "trail_m": [[1.2, 0.2, 4.4], [1.0, 0.2, 4.0]],
    }
    camera = {"stages": {}, "latency_ms": {}, "unique": {}, "active_tracks": 1, "pose": pose}
    monitor = _Snapshot({"cam0": camera | {"tracks_3d": []}})
    server = WebServer(monitor, "127.0.0.1", 0)
    server.start()
    try:
        # A pose but no positioned track: nothing to plot, the section stays hidden.
        empty = browse(server.url, tmp_path / "profile0", "--virtual-time-budget=2000", "--dump-dom")
        assert '<section id="space-section" hidden="">' in empty and 'class="topdown"' not in empty
        monitor.cameras["cam0"]["tracks_3d"] = [track]
        dom = browse(server.url, tmp_path / "profile", "--virtual-time-budget=2000", "--dump-dom")
    finally:
        server.stop()
    assert re.findall(r'<svg class="topdown"[^>]*data-frame="([^"]+)"', dom) == ["cam0_optical_frame"]
    line = re.search(r'data-camera="cam0">.*?<line x1="([-\d.]+)" y1="([-\d.]+)" x2="([-\d.]+)" y2="([-\d.]+)"', dom)
    x1, y1, x2, y2 = map(float, line.groups())
    assert x2 > x1 and y2 == y1  # looking along the plot's x
    dot = re.search(
        r'data-object="cam0 #4" data-cameras="cam0"><polyline points="[^"]+"[^>]*></polyline>'
        r'<circle cx="([-\d.]+)" cy="([-\d.]+)"',
        dom,
    )
    cx, cy = map(float, dot.groups())
    scale = (cx - x1) / 4.0  # 4 m ahead
    assert scale > 0 and abs((cy - y1) - scale * 1.0) < 0.5  # 1 m to the right: below the camera
    assert "person #4 4.1 m" in dom
