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
"""

from __future__ import annotations

import threading

import numpy as np
import zenoh

from shared import messages as m
from shared.depth_pairing import REASONS, DepthPairer
from shared.geometry import Intrinsics, StaticTransform, localize
from shared.settings import UsageError

DEPTH_SCALE_M = {"16UC1": 0.001, "32FC1": 1.0}
DEPTH_DTYPE = {"16UC1": np.dtype("<u2"), "32FC1": np.dtype("<f4")}


def parse_extrinsics(values: list[str], base_frame: str) -> dict[str, StaticTransform]:
    """``--extrinsics "[CAM=]x y z qx qy qz qw"`` (or ``x y z roll pitch yaw``), repeatable;
    without ``CAM=`` for every camera (key ``*``)."""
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


class DepthLocalizer:
    """Fills each detection's 3D position and size from the depth image paired with its
    frame, in the base frame of the camera's extrinsics; a camera without depth is left alone."""

    def __init__(
        self,
        session: zenoh.Session,
        svc,
        extrinsics: list[str] = (),
        base_frame: str = "base_link",
        tolerance_ms: float | None = None,
    ):
        self.svc = svc
        self.extrinsics = parse_extrinsics(list(extrinsics), base_frame)
        self.tolerance_ns = None if tolerance_ms is None else int(tolerance_ms * 1e6)
        self.lock = threading.Lock()
        self.pairers: dict[str, DepthPairer] = {}
        self.infos: dict[str, m.CameraInfo] = {}
        self._intrinsics: dict[tuple, Intrinsics | StaticTransform] = {}  # per camera, until its info changes
        k = svc.keys
        self._subs = [
            session.declare_subscriber(k.depth("*"), self._on_depth),
            session.declare_subscriber(k.camera_info("*"), self._on_info),
        ]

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
        info = self.svc.decode(sample, m.CameraInfo)
        if info is not None:
            with self.lock:
                if self.infos.get(info.camera_id) != info:
                    self._intrinsics = {k: v for k, v in self._intrinsics.items() if k[0] != info.camera_id}
                self.infos[info.camera_id] = info

    # -- the hook ------------------------------------------------------------------------------
    def fill(self, msg: m.Detections) -> None:
        """Set the 3D fields of ``msg.detections`` where this frame has usable depth."""
        with self.lock:
            pairer = self.pairers.get(msg.camera_id)
            info = self.infos.get(msg.camera_id)
            if pairer is None and info is None:
                return  # a camera without depth: per-camera 2D behaviour
            if pairer is None:
                pairer = self.pairers[msg.camera_id] = DepthPairer(self.tolerance_ns)
            pairing = pairer.pair(msg.stamp_ns, msg.width, msg.height)
        try:
            self._fill(msg, pairer, pairing, info)
        finally:
            self._count(msg.camera_id, info)

    def _fill(self, msg: m.Detections, pairer: DepthPairer, pairing, info: m.CameraInfo | None) -> None:
        if pairing.depth is None:
            return
        depth = self.svc.decode(pairing.depth, m.DepthFrame)
        if depth is None:
            with self.lock:
                pairer.reject(pairing, "missing")
            return
        if (depth.width, depth.height) != (msg.width, msg.height):
            with self.lock:
                pairer.reject(pairing, "wrong_size")
            return
        image = np.frombuffer(depth.data, DEPTH_DTYPE[depth.encoding]).reshape(depth.height, depth.width)
        if info is None or not msg.detections:
            if not _any_reading(image):
                with self.lock:
                    pairer.reject(pairing, "all_zeros")
            return
        intr, transform = self.intrinsics(info, msg.width, msg.height), self.transform(info)
        boxes = np.array([d.box for d in msg.detections], np.float64)
        loc = localize(
            boxes,
            image,
            intr,
            scale_m=DEPTH_SCALE_M[depth.encoding],
            transform=transform,
            optical_frame=info.frame_id or f"{msg.camera_id}_optical_frame",
        )
        if not loc.valid.any() and not _any_reading(image):  # the whole image only when no box had depth
            with self.lock:
                pairer.reject(pairing, "all_zeros")
            return
        rows = zip(
            msg.detections, loc.position_m.tolist(), loc.size_m.tolist(), loc.confidence.tolist(), loc.valid.tolist()
        )
        for det, position, size, confidence, valid in rows:
            if valid:
                det.position_m, det.size_m, det.position_frame = position, size, loc.frame
                det.depth_confidence = float(confidence)

    def intrinsics(self, info: m.CameraInfo, width: int, height: int) -> Intrinsics:
        """The camera's intrinsics for a ``width`` x ``height`` image (its camera_info's, scaled
        where the image was resized), cached per camera and size."""
        key = (info.camera_id, width, height)
        intr = self._intrinsics.get(key)
        if intr is None:
            intr = Intrinsics.of(info)
            if (intr.width, intr.height) != (width, height):
                intr = intr.scaled(width, height)
            self._intrinsics[key] = intr
        return intr

    def transform(self, info: m.CameraInfo) -> StaticTransform | None:
        """The detector's extrinsics for this camera, else those the camera publishes."""
        own = self.extrinsics.get(info.camera_id) or self.extrinsics.get("*")
        if own is not None or not (info.base_frame_id and len(info.base_from_optical) == 7):
            return own
        key = (info.camera_id, "transform")
        cached = self._intrinsics.get(key)
        if cached is None:
            values = info.base_from_optical
            cached = self._intrinsics[key] = StaticTransform(
                tuple(values[:3]),
                tuple(values[3:]),
                info.base_frame_id,
                info.frame_id or f"{info.camera_id}_optical_frame",
            )
        return cached

    def _count(self, camera_id: str, info) -> None:
        c = self.svc.counters
        with self.lock:
            pairers = list(self.pairers.values())
            if info is None:
                c["depth_no_camera_info"] += 1
        c["depth_paired"] = sum(p.paired for p in pairers)
        for reason in REASONS:
            c[f"depth_{reason}"] = sum(p.misses[reason] for p in pairers)

    def close(self) -> None:
        """Undeclare its subscribers."""
        for sub in self._subs:
            sub.undeclare()
