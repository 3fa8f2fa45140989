"""The detector's 3D: depth and camera_info in, ``position_m``/``size_m`` on each detection.

Subscribes ``vm/*/depth`` and ``vm/*/camera_info``. The callbacks only hold the sample (a depth
frame's stamp rides in its FrameHeader attachment); ``fill(msg)``, called where a frame's
Detections are built, pairs the frame with the depth of the nearest stamp (shared/depth_pairing),
decodes that one, and localises every box at once (shared/geometry). Positions are in the base
frame of the camera's extrinsics: the detector's ``--extrinsics`` for that camera, else those in
its CameraInfo, else the optical frame. A camera that never sent depth or camera_info is left
alone (no 3D, nothing counted); otherwise a frame without usable depth goes through without 3D
and the reason is counted (``depth_missing``, ``depth_misaligned``, ``depth_all_zeros``,
``depth_wrong_size``, ``depth_no_camera_info``).

The validation boundary for what feeds the geometry: a CameraInfo whose numbers are not a real
camera's (``camera_geometry``: focal lengths, principal point, distortion, extrinsics) is
counted (``rejected.zenoh.camera_info``), logged at a limited rate and dropped; the depth scale
and every position and size are checked in shared/geometry.localize, which never marks a
non-finite row valid. Per-camera state is bounded (``evicted.depth_cameras``,
``evicted.camera_infos``).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np
import zenoh

from shared import messages as m
from shared.depth_pairing import DepthPairer, Pairing
from shared.geometry import Intrinsics, StaticTransform, localize
from shared.handlers import BoundedMap
from shared.service import Service
from shared.settings import UsageError

DEPTH_SCALE_M = {"16UC1": 0.001, "32FC1": 1.0}
DEPTH_DTYPE: dict[str, np.dtype] = {"16UC1": np.dtype("<u2"), "32FC1": np.dtype("<f4")}
MAX_DEPTH_CAMERAS = 32
"""Cameras whose depth and camera_info one detector keeps (the least recently seen go first)."""


def parse_extrinsics(values: list[str], base_frame: str) -> dict[str, StaticTransform]:
    """``--extrinsics "[CAM=]x y z qx qy qz qw"`` (or ``x y z yaw pitch roll``, tf2
    static_transform_publisher's order), repeatable; without ``CAM=`` for every camera (key ``*``)."""
    out = {}
    for value in values:
        camera, sep, numbers = value.partition("=")
        camera, numbers = (camera.strip(), numbers) if sep else ("*", value)
        try:
            out[camera] = StaticTransform.parse(numbers, base_frame, f"{camera}_optical_frame")
        except ValueError as exc:
            raise UsageError(f"invalid setting extrinsics: {exc}") from None
    return out


def _any_reading(image: np.ndarray) -> bool:
    return bool(image.any()) if image.dtype.kind == "u" else bool(np.any(image > 0))


@dataclass
class CameraGeometry:
    """What a camera's CameraInfo says, checked: its intrinsics (and, per image size, scaled
    copies) and its own extrinsics."""

    info: m.CameraInfo
    intrinsics: Intrinsics
    transform: StaticTransform | None
    scaled: dict[tuple[int, int], Intrinsics] = field(default_factory=dict)

    def for_size(self, width: int, height: int) -> Intrinsics:
        """The intrinsics for a ``width`` x ``height`` image (scaled where it was resized)."""
        intr = self.scaled.get((width, height))
        if intr is None:
            intr = self.intrinsics
            if (intr.width, intr.height) != (width, height):
                intr = intr.scaled(width, height)
            if len(self.scaled) < 8:  # a camera has one or two sizes; a flood of them is not kept
                self.scaled[(width, height)] = intr
        return intr


def camera_geometry(info: m.CameraInfo) -> CameraGeometry:
    """The detector's one check of a CameraInfo: ValueError names what is not physically
    possible (a focal length, principal point or distortion out of range, a non-finite number,
    an extrinsic transform that is not finite or not a rotation)."""
    intr = Intrinsics.of(info)
    transform = None
    if info.base_frame_id and len(info.base_from_optical) == 7:
        values = info.base_from_optical
        transform = StaticTransform(
            (values[0], values[1], values[2]),
            (values[3], values[4], values[5], values[6]),
            info.base_frame_id,
            info.frame_id or f"{info.camera_id}_optical_frame",
        )
    return CameraGeometry(info, intr, transform)


class DepthLocalizer:
    """Fills each detection's 3D position and size from the depth image paired with its
    frame, in the base frame of the camera's extrinsics; a camera without depth is left alone.

    Per-camera state lives in bounded maps (``max_cameras`` each): depth held for invented
    cameras costs at most that many cameras' worth (``evicted.depth_cameras``,
    ``evicted.camera_infos``)."""

    def __init__(
        self,
        session: zenoh.Session,
        svc: Service,
        extrinsics: list[str] | tuple[str, ...] = (),
        base_frame: str = "base_link",
        tolerance_ms: float | None = None,
        *,
        max_cameras: int = MAX_DEPTH_CAMERAS,
    ):
        self.svc = svc
        self.extrinsics = parse_extrinsics(list(extrinsics), base_frame)
        self.tolerance_ns = None if tolerance_ms is None else int(tolerance_ms * 1e6)
        self.lock = threading.Lock()
        self.pairers: BoundedMap[str, DepthPairer] = BoundedMap(max_cameras, on_evict=self._pairer_evicted)
        self.cameras: BoundedMap[str, CameraGeometry] = BoundedMap(max_cameras, on_evict=self._camera_evicted)
        k = svc.keys
        self._subs = [
            session.declare_subscriber(k.depth("*"), self._on_depth),
            session.declare_subscriber(k.camera_info("*"), self._on_info),
        ]

    @property
    def infos(self) -> dict[str, m.CameraInfo]:
        """The CameraInfo taken (checked) of each camera."""
        with self.lock:
            return {camera_id: geo.info for camera_id, geo in self.cameras.items()}

    def _pairer_evicted(self, _camera_id: str, _pairer: DepthPairer) -> None:
        self.svc.counters["evicted.depth_cameras"] += 1

    def _camera_evicted(self, _camera_id: str, _geo: CameraGeometry) -> None:
        self.svc.counters["evicted.camera_infos"] += 1

    # -- callbacks: hold, don't decode pixels ----------------------------------------------------
    def _on_depth(self, sample: zenoh.Sample) -> None:
        header = m.decode_header(sample.attachment)
        if header is None:
            self.svc.counters["decode_errors"] += 1
            return
        camera_id = str(sample.key_expr).rsplit("/", 2)[-2]
        with self.lock:
            pairer = self.pairers.get(camera_id)
            if pairer is None:
                pairer = self.pairers[camera_id] = DepthPairer(self.tolerance_ns)
            pairer.add(header.stamp_ns, sample)

    def _on_info(self, sample: zenoh.Sample) -> None:
        """The validation boundary of camera_info: decoded (the schema), then checked as a
        camera (``camera_geometry``); a rejected one is counted and the camera keeps the last
        good one."""
        info = self.svc.decode(sample, m.CameraInfo)
        if info is None:
            return
        with self.lock:
            known = self.cameras.get(info.camera_id)
        if known is not None and known.info == info:
            return  # sent about once a second: unchanged
        try:
            geo = camera_geometry(info)
        except ValueError as exc:
            self.svc.counters["rejected.zenoh.camera_info"] += 1
            self.svc.warn.warning(f"camera_info:{info.camera_id}", f"rejected camera_info of {info.camera_id}: {exc}")
            return
        with self.lock:
            self.cameras[info.camera_id] = geo

    # -- the hook ------------------------------------------------------------------------------
    def fill(self, msg: m.Detections) -> None:
        """Set the 3D fields of ``msg.detections`` where this frame has usable depth."""
        with self.lock:
            pairer = self.pairers.get(msg.camera_id)
            geo = self.cameras.get(msg.camera_id)
            if pairer is None and geo is None:
                return  # a camera without depth: per-camera 2D behaviour
            if pairer is None:
                pairer = self.pairers[msg.camera_id] = DepthPairer(self.tolerance_ns)
            pairing = pairer.pair(msg.stamp_ns, msg.width, msg.height)
            # The counts follow the pairers' own (a rejection below moves one from paired).
            c = self.svc.counters
            c[f"depth_{pairing.reason}" if pairing.reason else "depth_paired"] += 1
            if geo is None:
                c["depth_no_camera_info"] += 1
        self._fill(msg, pairer, pairing, geo)

    def _reject(self, pairer: DepthPairer, pairing: Pairing, reason: str) -> None:
        with self.lock:
            pairer.reject(pairing, reason)
            self.svc.counters["depth_paired"] -= 1
            self.svc.counters[f"depth_{reason}"] += 1

    def _fill(self, msg: m.Detections, pairer: DepthPairer, pairing: Pairing, geo: CameraGeometry | None) -> None:
        if pairing.depth is None:
            return
        depth = self.svc.decode(pairing.depth, m.DepthFrame)
        if depth is None:
            return self._reject(pairer, pairing, "missing")
        if (depth.width, depth.height) != (msg.width, msg.height):
            return self._reject(pairer, pairing, "wrong_size")
        image = np.frombuffer(depth.data, DEPTH_DTYPE[depth.encoding]).reshape(depth.height, depth.width)
        if geo is None or not msg.detections:
            if not _any_reading(image):
                self._reject(pairer, pairing, "all_zeros")
            return None
        with self.lock:
            intr = geo.for_size(msg.width, msg.height)
        boxes = np.array([d.box for d in msg.detections], np.float64)
        loc = localize(
            boxes,
            image,
            intr,
            scale_m=DEPTH_SCALE_M[depth.encoding],
            transform=self.transform(geo),
            optical_frame=geo.info.frame_id or f"{msg.camera_id}_optical_frame",
        )
        if not loc.valid.any() and not _any_reading(image):  # the whole image only when no box had depth
            return self._reject(pairer, pairing, "all_zeros")
        rows = np.flatnonzero(loc.valid)
        table = np.concatenate((loc.position_m[rows], loc.size_m[rows], loc.confidence[rows, None]), axis=1).tolist()
        for i, row in zip(rows.tolist(), table):
            det = msg.detections[i]
            det.position_m, det.size_m, det.position_frame, det.depth_confidence = row[:3], row[3:5], loc.frame, row[5]
        return None

    def transform(self, geo: CameraGeometry) -> StaticTransform | None:
        """The detector's extrinsics for this camera, else those the camera publishes."""
        return self.extrinsics.get(geo.info.camera_id) or self.extrinsics.get("*") or geo.transform

    def close(self) -> None:
        """Undeclare its subscribers."""
        for sub in self._subs:
            sub.undeclare()
