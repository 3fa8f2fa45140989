"""Two RGB-D cameras side by side and people who walk from one's view into the other's.

Built here from known truth, so every expected value comes from it: the base frame is REP 103's
``base_link`` (x forward, y left, z up). camA stands at y = +1.5 m, camB at y = -1.5 m, both at
1.2 m looking along +x, with different intrinsics (camA with lens distortion). At x = 5 m camA
sees y in [-1.55, 4.55] and camB y in [-4.16, 1.16]: a person walking along y is handed over in
the 2.7 m both see. People are person crops cut from COCO images with the model's own boxes
(YOLOX-Nano scores each composited crop above 0.7 at 3-6 m), walking one after another so that
none hides another. Recorded folders are TUM layout with media timestamps far from the wall
clock (2011), camB's frames a fraction of a frame after camA's.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from services.sources.synthetic_rgbd import Figure, Scene
from shared.geometry import Intrinsics, StaticTransform
from tests.depth.scene import cut

CROPS = [  # (image, the model's own box on it)
    ("000000007511.jpg", (379, 242, 508, 480)),
    ("000000009483.jpg", (37, 62, 182, 480)),
]


@dataclass(frozen=True)
class Walker:
    crop: int
    start_s: float  # when it is at y_from
    y_from: float
    y_to: float
    x: float
    speed: float = 1.0  # m/s

    def figure(self, crops: list[np.ndarray]) -> Figure:
        direction = 1.0 if self.y_to > self.y_from else -1.0
        y0 = self.y_from - direction * self.speed * self.start_s  # where it is at t = 0
        return Figure(crops[self.crop], (self.x, y0, 0.85), 1.7, velocity=(0.0, direction * self.speed, 0.0))


WALKERS = [
    Walker(0, 0.0, 4.5, -4.5, 5.0),  # camA -> camB
    Walker(1, 9.0, -4.3, 4.3, 4.5),  # camB -> camA, after the first one has gone
]
PEOPLE = len(WALKERS)
DURATION_S = 18.0
FPS = 5.0
MEDIA_START_S = 1_305_031_102.0  # TUM's own era: never the wall clock
CAMB_PHASE_S = 0.07  # camB's shutter, a fraction of a frame after camA's

POSITIONS: dict[str, tuple[float, float, float]] = {"camA": (0.0, 1.5, 1.2), "camB": (0.0, -1.5, 1.2)}
CAMERAS: dict[str, dict[str, Any]] = {  # each camera's CameraInfo-like table
    "camA": {
        "width": 640,
        "height": 480,
        "fx": 525.0,
        "fy": 525.0,
        "cx": 319.5,
        "cy": 239.5,
        "distortion_model": "plumb_bob",
        "d": [-0.18, 0.04, 0.0007, -0.0005, 0.0],
    },
    "camB": {"width": 640, "height": 480, "fx": 600.0, "fy": 600.0, "cx": 322.0, "cy": 236.0, "d": []},
}
OPTICAL_IN_BASE = Rotation.from_matrix([[0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # x_opt=-y, y_opt=-z, z_opt=x


def intrinsics(camera: str) -> Intrinsics:
    i = CAMERAS[camera]
    return Intrinsics(
        i["width"], i["height"], i["fx"], i["fy"], i["cx"], i["cy"], i.get("distortion_model", "none"), tuple(i["d"])
    )


def pose(camera: str) -> StaticTransform:
    q = OPTICAL_IN_BASE.as_quat()
    return StaticTransform(POSITIONS[camera], tuple(q), "base_link", f"{camera}_optical_frame")


def extrinsics_text(camera: str) -> str:
    """``x y z qx qy qz qw``, as ``--extrinsics`` takes it."""
    return " ".join(f"{v:.9f}" for v in pose(camera).as_list())


def crops(images: Path) -> list[np.ndarray]:
    return cut(images, CROPS)


def scene(images: Path, camera: str) -> Scene:
    figures = [w.figure(crops(images)) for w in WALKERS]
    return Scene(figures, intrinsics(camera), pose(camera), seed=1 if camera == "camB" else 0)


def frame_times(camera: str) -> list[float]:
    """Scene times of the camera's frames (s); its media stamps are MEDIA_START_S plus these."""
    phase = CAMB_PHASE_S if camera == "camB" else 0.0
    return [phase + i / FPS for i in range(int(DURATION_S * FPS))]


def write_tum(folder: Path, images: Path, camera: str) -> int:
    """The camera's recording as a TUM folder (rgb/, depth/ in mm with camera_info.json saying
    so, rgb.txt and depth.txt); returns its frame count."""
    world = scene(images, camera)
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    lines = []
    for i, t in enumerate(frame_times(camera)):
        colour, depth, _ = world.render(t, i)
        stamp = f"{MEDIA_START_S + t:.6f}"
        cv2.imwrite(str(folder / "rgb" / f"{stamp}.png"), colour)
        cv2.imwrite(str(folder / "depth" / f"{stamp}.png"), depth)
        lines.append(stamp)
    for kind in ("rgb", "depth"):
        listing = "".join(f"{s} {kind}/{s}.png\n" for s in lines)
        (folder / f"{kind}.txt").write_text(f"# {kind} images\n# timestamp filename\n{listing}")
    (folder / "camera_info.json").write_text(json.dumps({**CAMERAS[camera], "depth_scale": 1000.0}))
    return len(lines)


def settings_toml(folders: dict[str, Path]) -> str:
    """A settings file with one [[cameras]] entry per camera: its folder, intrinsics and pose."""
    out = []
    for camera, folder in folders.items():
        table = ", ".join(f"{k} = {json.dumps(v)}" for k, v in CAMERAS[camera].items())
        out.append(
            f'[[cameras]]\ncamera_id = "{camera}"\nsource = "{folder}"\n'
            f'extrinsics = "{extrinsics_text(camera)}"\nbase_frame = "base_link"\ncamera_info = {{ {table} }}\n'
        )
    return "\n".join(out)
