"""Two plain RGB cameras (no depth) with ground planes into one frame see the same people: with
the planes, each person is one object across the cameras; without them, one per camera (#30:
"a ground plane also gives one count across overlapping cameras that have no depth")."""

from __future__ import annotations

import json
from pathlib import Path

from services.detector.ground import GroundLocalizer
from services.zones.spec import GroundSpec
from tests.helpers_up import LOSSLESS_ONCE, QUIET, on_assets, start_up
from tests.samples import detections, person

FRAMES = 400
"""Enough of the demo for its first people to walk in (the first is confirmed near frame 70)."""
PLANE = [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 1.0]
"""1 px = 1 cm on the floor: the same plane for both cameras, as two cameras side by side have
once each is calibrated (visionmesh calibrate) into the one base frame."""


def test_the_foot_point_goes_through_the_plane():
    loc = GroundLocalizer([GroundSpec(camera="cam0", frame="map", homography=PLANE)])
    msg = detections([person([100, 50, 140, 250])], camera_id="cam0")
    other = detections([person([100, 50, 140, 250])], camera_id="cam9")
    loc.fill(msg)
    loc.fill(other)
    det = msg.detections[0]
    assert det.position_m == [1.2, 2.5, 0.0] and det.position_frame == "map"
    assert abs(det.size_m[0] - 0.4) < 1e-9
    assert other.detections[0].position_m is None  # a camera without a plane is left alone


def run(tmp_path: Path, shared_data: Path, name: str, settings: str) -> dict:
    toml = tmp_path / f"{name}.toml"
    toml.write_text(settings)
    summary = tmp_path / f"{name}.json"
    demo = "videos/one-by-one-person-detection.mp4"
    up = start_up(
        tmp_path,
        *on_assets(shared_data, demo, demo),
        *LOSSLESS_ONCE,
        "--settings", str(toml), "--summary-json", str(summary),
        "--camera-args", f"--max-frames {FRAMES}", *QUIET,
        name=name,
    )  # fmt: skip
    try:
        code = up.wait(900)
    finally:
        up.stop()
    assert code == 0, up.log_tail(4000)
    return json.loads(summary.read_text())


def persons(summary: dict) -> list[int]:
    return [c.get("unique", {}).get("person", 0) for c in summary["cameras"].values()]


def test_two_plain_cameras_with_ground_planes_count_each_person_once(tmp_path, shared_data):
    apart = run(tmp_path, shared_data, "apart", "")
    plane = 'frame = "base_link"\nhomography = ' + str(PLANE)
    planes = "".join(f'[[ground]]\ncamera = "{cam}"\n{plane}\n' for cam in ("cam0", "cam1"))
    fused = run(tmp_path, shared_data, "fused", planes)
    each = persons(apart)
    assert len(each) == 2 and each[0] == each[1] >= 1, apart  # the same video: the same people
    assert sum(persons(fused)) == each[0], fused  # one object per person across the two cameras
