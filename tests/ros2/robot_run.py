"""The tests' scaffolding around the stand-in robot (tests/ros2/stand_in.py): the robot on a free
port with its camera running, ``visionmesh up`` against it, and what the tests read back."""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from services.sources.source import SourceError
from tests.harness import Proc, free_port, visionmesh
from tests.ros2.stand_in import IMAGE_DDS, IMAGE_HASH, FakeNode, router_config


@dataclass
class Robot:
    endpoint: str
    camera: object  # a FakeCamera or FakeRGBDCamera thread, started
    nodes: dict[str, FakeNode] = field(default_factory=dict)


@contextlib.contextmanager
def robot(camera_node: str, make_camera, *nodes: str):
    """A router like rmw_zenohd on a free port, the node ``camera_node`` publishing with the
    camera ``make_camera(node)``, and more ``nodes`` by name; all closed afterwards."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with contextlib.ExitStack() as stack:  # whatever was opened is closed, a failed start too
        router = zenoh.open(router_config(endpoint))
        stack.callback(router.close)
        opened = {}
        for name in (camera_node, *nodes):
            opened[name] = FakeNode(endpoint, name)
            stack.callback(opened[name].close)
        camera = make_camera(opened[camera_node])
        camera.start()
        stack.callback(camera.join, 2)
        stack.callback(camera.stop.set)
        yield Robot(endpoint, camera, opened)


def up_against(robot: Robot, door: str, shared_data: Path, tmp_path: Path, source: str, *flags: str) -> Proc:
    """``visionmesh up`` of camera, detector and tracker on ``source``, bridged to the robot's
    router, its own router listening on ``door``; ``flags``: more of up's options."""
    argv = visionmesh(
        "up",
        "--source",
        source,
        "--ros2",
        robot.endpoint,
        "--assets",
        str(shared_data),
        "--services",
        "camera,detector,tracker",
        *flags,
        "--listen",
        door,
        "--quiet",
        "--log-level",
        "warning",
    )
    return Proc("up", argv, tmp_path)


def read_until(source, count: int, keep, timeout: float = 20.0) -> list:
    """``keep(image)`` of the images read from ``source``, where not None, until there are ``count``
    of them or ``timeout`` passes; reads that fail (no image yet) are skipped."""
    kept = []
    deadline = time.monotonic() + timeout
    while len(kept) < count and time.monotonic() < deadline:
        try:
            item = keep(source.read())
        except SourceError:
            continue
        if item is not None:
            kept.append(item)
    return kept


def boxes2d(msg) -> list[tuple]:
    """(centre x, centre y, width, height, class id, score, id) of each Detection2D of ``msg``."""
    return [
        (
            d.bbox.center.position.x,
            d.bbox.center.position.y,
            d.bbox.size_x,
            d.bbox.size_y,
            d.results[0].hypothesis.class_id,
            d.results[0].hypothesis.score,
            d.id,
        )
        for d in msg.detections
    ]


def subscribes_to_the_camera(fields: list[list[str]]) -> bool:
    """Whether the liveliness tokens (split at '/') hold the camera source's subscriber to /cam/image_raw."""
    return any(
        len(f) == 13
        and f[5] == "MS"
        and f[8] == "visionmesh_camera"
        and f[9] == "%cam%image_raw"
        and f[10:12] == [IMAGE_DDS, IMAGE_HASH]
        for f in fields
    )
