"""``--source ros2:/camera/image_raw``: a ROS 2 camera topic as a frame source, over rmw_zenoh.

Spec: ``ros2:TOPIC[?endpoint=E[,E2]&mode=client|peer&domain=N&distro=D&type=raw|compressed&node=NAME``
``&depth=DEPTH_TOPIC&camera_info=INFO_TOPIC]``

- ``endpoint``: the robot's Zenoh router (``rmw_zenohd``), default ``tcp/localhost:7447``.
  The source opens its own session there, apart from the camera's session to the pipeline;
  ``visionmesh up --ros2 ENDPOINT`` fills it in. ``mode``: ``client`` (default: the router
  carries the images, since rmw_zenoh's nodes listen on localhost only) or ``peer`` (same host:
  straight from the camera node, found by gossip, as rmw_zenoh's own nodes do).
- ``domain``: default ``$ROS_DOMAIN_ID``, else 0. ``distro``: default jazzy (sets the type hash).
- ``type``: ``compressed`` (sensor_msgs/CompressedImage, JPEG or PNG) if the topic ends in
  ``/compressed``, else ``raw`` (sensor_msgs/Image: bgr8, rgb8, mono8, bgra8, rgba8, yuv422,
  mono16, 16UC1).

- ``depth``: an aligned depth topic (sensor_msgs/Image ``16UC1``/``mono16`` mm or ``32FC1`` m, the
  size of the colour image, e.g. realsense2_camera's ``/camera/aligned_depth_to_color/image_raw``);
  ``camera_info``: its sensor_msgs/CameraInfo topic. After ``read()``, ``depth`` is the depth image
  of the nearest stamp (shared/depth_pairing; None and the reason counted in ``depth_misses``
  when there is none) and ``camera_info`` the latest intrinsics, which the camera publishes on
  ``vm/<cam>/depth`` and ``vm/<cam>/camera_info`` (services/camera/rgbd_publish.py). Without
  ``depth=`` the source has no ``depth`` attribute at all (a 2D camera).

The newest image wins: one slot, overwritten by each sample. ``stamp_ns`` is the ROS header
stamp of the image ``read()`` returned last, which the camera service gives its frame as capture
time. A subscriber token (and a node token) make it visible to ``ros2 node list``/``topic info``.

Every payload goes through one validation boundary, services/sources/ros2_cdr.py: a refused
image raises ``Rejected`` from ``read()`` (the camera counts ``rejected.ros2.<reason>`` and reads
on), a refused depth image or camera_info is counted in ``rejects``; neither ends the camera.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import Literal
from urllib.parse import parse_qs, urlencode

import numpy as np
import zenoh

from services.ros2 import wire
from services.ros2.node import NodeConfig, RosNode, default_domain
from services.sources import ros2_cdr
from services.sources.base import Source, SourceError, SourceInfo
from services.sources.rejects import RejectCounter, Rejected
from shared import rosmsg
from shared.depth_pairing import DepthPairer
from shared.geometry import Intrinsics
from shared.settings import CommonSettings, UsageError
from shared.zsession import check_endpoint, open_session

PREFIX = "ros2:"
DEFAULT_ENDPOINT = "tcp/localhost:7447"
SILENCE_S = 2.0
"""read() waits this long for an image before it reports a SourceError (and is called again)."""
DEPTH_WAIT_S = 0.1
"""read() waits this long for a depth image at least as new as the colour one (they travel apart)."""
OPTIONS = ("endpoint", "mode", "domain", "distro", "type", "node", "depth", "camera_info")
log = logging.getLogger("visionmesh.camera.ros2")


@dataclass(frozen=True)
class Ros2Spec:
    topic: str
    endpoints: tuple[str, ...]
    domain: int
    distro: str
    typename: str
    node: str
    mode: Literal["client", "peer"] = "client"
    depth: str = ""
    camera_info: str = ""


def claims(spec: str) -> bool:
    return spec.startswith(PREFIX)


def parse_spec(spec: str) -> Ros2Spec:
    """The parts of a ``ros2:`` spec; UsageError naming what is wrong."""
    topic, _, query = spec[len(PREFIX) :].partition("?")
    opts = {k: v[-1] for k, v in parse_qs(query, keep_blank_values=True).items()}
    unknown = set(opts) - set(OPTIONS)
    if unknown:
        raise UsageError(f"bad ros2 source {spec!r}: unknown option {min(unknown)!r} ({', '.join(OPTIONS)})")
    if (opts.get("mode") or "client") not in ("client", "peer"):
        raise UsageError(f"bad ros2 source {spec!r}: mode is client or peer")
    mode: Literal["client", "peer"] = "peer" if opts.get("mode") == "peer" else "client"
    try:
        topic, depth, info = (
            wire.resolve_topic(name if name.startswith("/") else "/" + name) if name else ""
            for name in (topic, opts.get("depth"), opts.get("camera_info"))
        )
        domain = int(opts["domain"]) if opts.get("domain") else default_domain()
    except ValueError as exc:
        raise UsageError(f"bad ros2 source {spec!r}: {exc}") from None
    distro = opts.get("distro") or "jazzy"
    if distro not in wire.DISTROS:
        raise UsageError(f"bad ros2 source {spec!r}: distro one of {', '.join(wire.DISTROS)}")
    kind = opts.get("type") or ("compressed" if topic.endswith("/compressed") else "raw")
    if kind not in ("raw", "compressed"):
        raise UsageError(f"bad ros2 source {spec!r}: type is raw or compressed")
    endpoints = tuple(check_endpoint(e) for e in (opts.get("endpoint") or DEFAULT_ENDPOINT).split(",") if e)
    return Ros2Spec(
        topic,
        endpoints,
        domain,
        distro,
        rosmsg.COMPRESSED_IMAGE if kind == "compressed" else rosmsg.IMAGE,
        opts.get("node") or "visionmesh_camera",
        mode,
        depth,
        info,
    )


def with_endpoint(spec: str, endpoint: str) -> str:
    """``spec`` with ``endpoint`` added unless it names one (how ``up --ros2`` reaches the robot)."""
    if not claims(spec) or "endpoint=" in spec:
        return spec
    return spec + ("&" if "?" in spec else "?") + urlencode({"endpoint": endpoint}, safe="/:,")


class Ros2Source(Source):
    clock = "source: ros2 header stamps"

    def __init__(self, spec: str):
        self.spec = parse_spec(spec)
        self.info = SourceInfo("ros2", 30.0, None)
        self.stamp_ns: int | None = None
        self.replaced = 0
        self._latest: zenoh.Sample | None = None
        self._cond = threading.Condition()
        self._conflicts: set[str] = set()
        self._stack = contextlib.ExitStack()
        self.session = self._stack.enter_context(
            open_session(
                CommonSettings(connect=list(self.spec.endpoints), zenoh_mode=self.spec.mode, multicast_scouting=False)
            )
        )
        s = self.spec
        config = NodeConfig(domain=s.domain, distro=s.distro, name=node_name_ok(s.node))
        self.node = RosNode(self.session, config)
        self.node.subscriber(s.topic, s.typename, wire.qos(reliable=False, depth=1), self._on_sample)
        self._pairer = DepthPairer()
        self._depth_newest = -1
        self._info_sample: zenoh.Sample | None = None
        self.depth_misses: Counter[str] = Counter()
        self.rejects = RejectCounter(log)
        """Depth images and camera_info refused by services/sources/ros2_cdr.py (the colour
        image's refusal is raised from ``read()``)."""
        if s.depth:
            self.depth: np.ndarray | None = None
            self.node.subscriber(s.depth, rosmsg.IMAGE, wire.qos(reliable=False, depth=5), self._on_depth)
        if s.camera_info:
            self.camera_info: Intrinsics | None = None
            self.node.subscriber(s.camera_info, rosmsg.CAMERA_INFO, wire.qos(reliable=True, depth=1), self._on_info)
        self.node.watch_type_hashes(self._on_conflict)

    def _on_depth(self, sample: zenoh.Sample) -> None:
        try:
            stamp = ros2_cdr.stamp_of(sample.payload.to_bytes()[:12])
        except Rejected as exc:
            self.rejects.add(exc)
            return
        with self._cond:
            self._pairer.add(stamp, sample)
            self._depth_newest = max(self._depth_newest, stamp)
            self._cond.notify_all()

    def _on_info(self, sample: zenoh.Sample) -> None:
        self._info_sample = sample

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._cond:
            if self._latest is not None:
                self.replaced += 1
            self._latest = sample
            self._cond.notify()

    def _on_conflict(self, ours: wire.Token, remote: wire.Token) -> None:
        if remote.type_hash not in self._conflicts:
            self._conflicts.add(remote.type_hash)
            log.warning(
                "%s is published with type hash %s, we expect %s (%s): no image will arrive;"
                " set distro= in the source spec",
                ours.topic,
                remote.type_hash,
                ours.type_hash,
                self.spec.distro,
            )

    def read(self) -> np.ndarray:
        with self._cond:
            if not self._cond.wait_for(lambda: self._latest is not None, SILENCE_S):
                raise SourceError(
                    f"no image on {self.spec.topic} for {SILENCE_S:g} s (domain "
                    f"{self.spec.domain}, {self.spec.distro}): is the robot's camera"
                    " publishing?"
                )
            sample, self._latest = self._latest, None
        assert sample is not None  # what the wait above waited for
        # Rejected (a SourceError) goes to the camera, which counts it and reads the next image.
        img, stamp = ros2_cdr.image(sample.payload.to_bytes(), self.spec.typename, self.spec.distro)
        self.stamp_ns = stamp or None  # an unstamped image (0) takes the host clock
        self._read_info()
        if self.spec.depth:
            self.depth = self._paired_depth(stamp, img.shape[1], img.shape[0])
        return img

    def _read_info(self) -> None:
        sample, self._info_sample = self._info_sample, None
        if sample is None:
            return
        try:
            self.camera_info = ros2_cdr.camera_info(sample.payload.to_bytes(), self.spec.distro)
        except Rejected as exc:
            self.rejects.add(exc)

    def _paired_depth(self, stamp: int, width: int, height: int) -> np.ndarray | None:
        """The depth image for the colour image of ``stamp``, or None with the reason counted."""
        deadline = time.monotonic() + DEPTH_WAIT_S
        with self._cond:
            self._cond.wait_for(lambda: self._depth_newest >= stamp, max(0.0, deadline - time.monotonic()))
            pairing = self._pairer.pair(stamp, width, height)
        if pairing.depth is not None:
            try:
                depth, _ = ros2_cdr.depth_image(pairing.depth.payload.to_bytes(), self.spec.distro)
            except Rejected as exc:
                self.rejects.add(exc)
                pairing = self._pairer.reject(pairing, "missing")
            else:
                if depth.shape != (height, width):
                    pairing = self._pairer.reject(pairing, "wrong_size")
                elif not (depth > 0).any():
                    pairing = self._pairer.reject(pairing, "all_zeros")
                else:
                    return depth
        reason = pairing.reason or "missing"
        self.depth_misses[reason] += 1
        self._once(
            reason,
            "%s: no depth for an image (%s; %s so far)",
            self.spec.depth,
            pairing.reason,
            dict(self.depth_misses),
        )
        return None

    def _once(self, what: str, fmt: str, *args) -> None:
        if what not in self._conflicts:
            self._conflicts.add(what)
            log.warning(fmt, *args)

    def close(self) -> None:
        self.node.close()
        self._stack.close()


def node_name_ok(name: str) -> str:
    if not name or wire.ros_name(name) != name:
        raise UsageError(f"bad ros2 source node name {name!r}: letters, digits and '_'")
    return name
