"""The camera's depth and camera_info: ``vm/<cam>/depth`` and ``vm/<cam>/camera_info``.

The camera calls ``on_frame(frame)`` for each frame it makes, right after reading it (so before
the frame itself goes out, and a consumer that has the frame has its depth). Any source may
provide depth, duck-typed: after ``read()`` it sets ``depth`` (uint16 mm or float32 m, aligned to
the image, or None), ``camera_info`` (``shared.geometry.Intrinsics`` or a ``CameraInfo``
message) and ``transform`` (``StaticTransform`` or None). The settings ``camera_info``,
``extrinsics`` and ``base_frame`` provide or override them. Depth is resized with the frame
(nearest neighbour) and the intrinsics scaled with it. camera_info goes out with the first
frame and then about once a second.
"""

from __future__ import annotations

import json
import time
from typing import Literal

import cv2
import numpy as np
import zenoh

from services.sources.rgbd import intrinsics_from
from services.sources.source import Source
from shared import messages as m
from shared.geometry import Intrinsics, StaticTransform
from shared.service import Service, about_frame
from shared.settings import UsageError

INFO_PERIOD_S = 1.0


def parse_camera_info(value) -> dict | None:
    """The ``camera_info`` setting: a TOML table, JSON text, or "fx fy cx cy [d0 .. d7]"."""
    if isinstance(value, dict):
        return value
    text = str(value or "").strip()
    if not text:
        return None
    if text.startswith("{"):
        try:
            return json.loads(text)
        except json.JSONDecodeError as exc:
            raise UsageError(f"invalid setting camera_info: {exc}") from None
    try:
        numbers = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise UsageError(f"invalid setting camera_info: {text!r}, expected 'fx fy cx cy [d...]'") from None
    if len(numbers) not in (4, 8, 9, 12):
        raise UsageError(
            f"invalid setting camera_info: {text!r}, expected fx fy cx cy and 0, 4, 5 or 8 distortion coefficients"
        )
    fx, fy, cx, cy, *d = numbers
    return {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "d": d}


def parse_extrinsics(text: str, base_frame: str, optical_frame: str) -> StaticTransform | None:
    if not text.strip():
        return None
    try:
        return StaticTransform.parse(text, base_frame, optical_frame)
    except ValueError as exc:
        raise UsageError(f"invalid setting extrinsics: {exc}") from None


class RGBDPublisher:
    def __init__(self, svc: Service, s, source: Source) -> None:
        """``s``: the camera's settings (camera_id, camera_info, extrinsics, base_frame, flow)."""
        self.svc = svc
        self.source = source
        self.camera_id = s.camera_id
        self.optical_frame = f"{s.camera_id}_optical_frame"
        self.info_table = parse_camera_info(getattr(s, "camera_info", ""))
        self.transform = parse_extrinsics(
            getattr(s, "extrinsics", ""), getattr(s, "base_frame", "base_link"), self.optical_frame
        )
        self.lossless = getattr(s, "flow", "live") == "lossless"
        self.has_depth = hasattr(source, "depth")
        self.enabled = self.has_depth or self.info_table is not None or self.transform is not None
        self._depth_pub: zenoh.Publisher | None = None
        self._info_pub: zenoh.Publisher | None = None
        self._last_info = -1e9
        self._intrinsics: dict[tuple[int, int], Intrinsics] = {}

    def intrinsics(self, width: int, height: int) -> Intrinsics | None:
        """The settings' intrinsics, else the source's, for an image of this size."""
        cached = self._intrinsics.get((width, height))
        if cached is None:
            own = getattr(self.source, "camera_info", None)
            if own is not None and not isinstance(own, Intrinsics):
                own = Intrinsics.of(own)
            if self.info_table is not None:
                cached = intrinsics_from(self.info_table, width, height)
            elif own is not None:
                cached = own if (own.width, own.height) == (width, height) else own.scaled(width, height)
            if cached is not None:
                self._intrinsics[(width, height)] = cached
        return cached

    def on_frame(self, frame: m.Frame) -> None:
        if not self.enabled:
            return
        with self.svc.guard("rgbd"):
            if self.has_depth:
                self._publish_depth(frame, getattr(self.source, "depth", None))
            now = time.monotonic()
            if now - self._last_info >= INFO_PERIOD_S:
                self._publish_info(frame)
                self._last_info = now

    def _publish_depth(self, frame: m.Frame, depth: np.ndarray | None) -> None:
        if depth is None:
            self.svc.counters["depth_missing"] += 1
            return
        if depth.shape[:2] != (frame.height, frame.width):
            depth = cv2.resize(depth, (frame.width, frame.height), interpolation=cv2.INTER_NEAREST)
        encoding: Literal["16UC1", "32FC1"] = "16UC1" if depth.dtype == np.uint16 else "32FC1"
        depth = np.ascontiguousarray(depth, np.uint16 if encoding == "16UC1" else "<f4")
        if self._depth_pub is None:
            self._depth_pub = self.svc.publisher(
                self.svc.keys.depth(self.camera_id), m.DepthFrame, lossless=self.lossless
            )
        msg = m.DepthFrame(
            **about_frame(frame),  # the depth image is resized to its frame's size above
            encoding=encoding,
            data=depth.data.cast("B"),
            publish_ns=time.time_ns(),
        )
        # The header rides along as with frames: a consumer pairs by stamp without decoding pixels.
        header = m.FrameHeader(frame.seq, frame.stamp_ns, "", frame.stream)
        self._depth_pub.put(m.encode(msg), attachment=m.encode_header(header))
        self.svc.counters["depth_published"] += 1

    def _publish_info(self, frame: m.Frame) -> None:
        intr = self.intrinsics(frame.width, frame.height)
        if intr is None:
            return
        transform = self.transform or getattr(self.source, "transform", None)
        if self._info_pub is None:
            self._info_pub = self.svc.publisher(self.svc.keys.camera_info(self.camera_id), m.CameraInfo, lossless=True)
        info = m.CameraInfo.of(self.camera_id, frame.stamp_ns, intr, self.optical_frame, transform)
        self._info_pub.put(m.encode(info))
        self.svc.counters["camera_info_published"] += 1
