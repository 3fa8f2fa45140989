"""The depth tests' world: three people standing in front of two cameras that overlap.

The base frame is REP 103's ``base_link`` (x forward, y left, z up). Each camera's pose is built
here with scipy (an independent reference): the optical frame (x right, y down, z forward)
turned to look along +x, then yawed, at a height of 1.2 m. People are person crops from
``../shared/data/images`` (boxes the detector finds on the originals), 1.7 m tall, centred at
0.85 m (standing on the floor).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from services.sources.synthetic_rgbd import Figure, Scene
from shared.geometry import Intrinsics, StaticTransform

PERSON_CROPS = [
    ("000000001000.jpg", (261, 91, 357, 423)),
    ("000000009483.jpg", (38, 63, 182, 480)),
    ("000000009891.jpg", (206, 89, 348, 431)),
]
PEOPLE_BASE = [(4.0, 0.9, 0.85), (3.2, -0.4, 0.85), (5.0, -1.7, 0.85)]
CAMERA_INFO = {
    "width": 640,
    "height": 480,
    "fx": 525.0,
    "fy": 525.0,
    "cx": 319.5,
    "cy": 239.5,
    "distortion_model": "plumb_bob",
    "d": [-0.18, 0.04, 0.0007, -0.0005, 0.0],
}
INTRINSICS = Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5, "plumb_bob", (-0.18, 0.04, 0.0007, -0.0005, 0.0))
# Optical axes in base_link: x_opt = -y, y_opt = -z, z_opt = +x.
OPTICAL_IN_BASE = Rotation.from_matrix([[0, 0, 1], [-1, 0, 0], [0, -1, 0]])
CAMERAS = {"camA": ((0.0, 0.5, 1.2), -6.0), "camB": ((0.4, -0.9, 1.2), 9.0)}  # position, yaw (deg)


def camera_rotation(yaw_deg: float) -> Rotation:
    return Rotation.from_euler("z", yaw_deg, degrees=True) * OPTICAL_IN_BASE


def camera_pose(name: str) -> StaticTransform:
    position, yaw = CAMERAS[name]
    q = camera_rotation(yaw).as_quat()  # x, y, z, w
    return StaticTransform(position, tuple(q), "base_link", f"{name}_optical_frame")


def extrinsics_text(name: str) -> str:
    return " ".join(f"{v:.9f}" for v in camera_pose(name).as_list())


def cut(images: Path, boxes: list[tuple[str, tuple[int, int, int, int]]]) -> list[np.ndarray]:
    """The crops ``(image name, box)`` of the COCO images in ``images``."""
    out = []
    for name, (x1, y1, x2, y2) in boxes:
        img = cv2.imread(str(images / name), cv2.IMREAD_COLOR)
        assert img is not None, name
        out.append(img[y1:y2, x1:x2].copy())
    return out


def person_crops(images: Path) -> list[np.ndarray]:
    return cut(images, PERSON_CROPS)


def scene(images: Path, camera: str, **options) -> Scene:
    figures = [Figure(crop, pos, 1.7) for crop, pos in zip(person_crops(images), PEOPLE_BASE)]
    return Scene(figures, INTRINSICS, camera_pose(camera), **options)


def write_scene_json(path: Path, images: Path, camera: str, people: int = 3) -> Path:
    """The same scene (its first ``people``) as a file for ``--source synthetic-rgbd:FILE.json``."""
    figures = [
        {"image": str(images / name), "crop": list(box), "position": list(pos), "height_m": 1.7}
        for (name, box), pos in zip(PERSON_CROPS, PEOPLE_BASE)
    ]
    spec = {
        "camera": CAMERA_INFO,
        "extrinsics": extrinsics_text(camera),
        "base_frame": "base_link",
        "optical_frame": f"{camera}_optical_frame",
        "figures": figures[:people],
    }
    path.write_text(json.dumps(spec))
    return path
