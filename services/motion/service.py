"""``visionmesh motion``: live frames in; ``Motion`` per frame out, and with ``--filters`` the
classical chain's mono8 output as Frames on ``vm/<cam>/filtered``.

A thin shell around core.py and filters.py: the newest frame per camera wins (the callback
only stores it), one worker runs the cores. Frames assigned to a lossless consumer are not
ours: motion gating is a live-flow feature.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Annotated, Literal

import cv2
import numpy as np
import zenoh
from msgspec import Meta

from services.motion.core import MotionConfig, MotionDetector, parse_polygon
from services.motion.filters import FilterChain, parse_chain
from shared import messages as m
from shared.frames import frame_image
from shared.handlers import LatestPerKey
from shared.service import Service, about_frame, serve
from shared.settings import CommonSettings, UsageError, add_flags, load


class MotionSettings(CommonSettings, kw_only=True, forbid_unknown_fields=True):
    cameras: Annotated[list[str], Meta(description="camera ids to watch (default: all)")] = []
    width: Annotated[
        int, Meta(description="processing width in pixels (the frame is downscaled to it)", ge=16, le=4096)
    ] = 160
    blur: Annotated[int, Meta(description="Gaussian blur kernel before the background model (odd)", ge=1, le=31)] = 5
    sensitivity: Annotated[
        int,
        Meta(
            description="1-100: a pixel moves when its grey level changes by more than 101 - sensitivity", ge=1, le=100
        ),
    ] = 75
    min_area: Annotated[float, Meta(description="smallest moving region, as a fraction of the frame", ge=0, lt=1)] = (
        0.001
    )
    alpha: Annotated[float, Meta(description="background learning rate per frame", gt=0, le=1)] = 0.05
    dilate: Annotated[int, Meta(description="3x3 dilation iterations joining the parts of one object", ge=0, le=20)] = 2
    background: Annotated[
        Literal["average", "mog2"],
        Meta(
            description=(
                "background model (average: running average with lighting compensation, measured in bench/motion.py)"
            )
        ),
    ] = "average"
    mask: Annotated[
        list[str], Meta(description="polygon to ignore, 'X:Y X:Y X:Y ...' in source pixels (repeatable)")
    ] = []
    edges: Annotated[bool, Meta(description="also report Canny edge density")] = False
    canny_low: Annotated[int, Meta(description="Canny low threshold for the edge density", ge=0, le=1000)] = 50
    canny_high: Annotated[int, Meta(description="Canny high threshold for the edge density", ge=0, le=1000)] = 150
    filters: Annotated[
        list[str],
        Meta(
            description=(
                "classical chain published as mono8 on vm/<cam>/filtered, e.g. gray,blur:5,canny:50:150 (empty: none)"
            )
        ),
    ] = []


def motion_config(s: MotionSettings) -> MotionConfig:
    """The motion core's MotionConfig from the settings; UsageError for a bad value or mask."""
    try:
        masks = tuple(parse_polygon(text) for text in s.mask)
        return MotionConfig(
            width=s.width,
            blur=s.blur,
            sensitivity=s.sensitivity,
            min_area=s.min_area,
            alpha=s.alpha,
            dilate=s.dilate,
            background=s.background,
            masks=masks,
            edges=s.edges,
            canny_low=s.canny_low,
            canny_high=s.canny_high,
        )
    except ValueError as exc:
        raise UsageError(f"invalid setting: {exc}") from None


def filter_chain(s: MotionSettings) -> FilterChain | None:
    """The ``--filters`` chain, or None for none; UsageError where it does not parse."""
    if not s.filters:
        return None
    try:
        return parse_chain(s.filters)
    except ValueError as exc:
        raise UsageError(f"invalid setting filters: {exc}") from None


class MotionService:
    def __init__(self, session: zenoh.Session, s: MotionSettings):
        self.s = s
        self.config = motion_config(s)
        self.chain = filter_chain(s)
        self.svc = Service(session, "motion", s)
        self.svc.info.update(background=s.background, filters=",".join(self.chain.spec) if self.chain else "")
        self.detectors: dict[str, tuple[str, MotionDetector]] = {}  # camera -> (stream, detector)
        self.pubs: dict[tuple[str, str], zenoh.Publisher] = {}
        self.motion_ms: deque[float] = deque(maxlen=200)
        self.latest = LatestPerKey()
        self._sub = session.declare_subscriber(self.svc.keys.frame("*"), self.latest)

    def _pub(self, camera_id: str, stream: str) -> zenoh.Publisher:
        pub = self.pubs.get((camera_id, stream))
        if pub is None:
            key = self.svc.keys.motion(camera_id) if stream == "motion" else self.svc.keys.filtered(camera_id)
            pub = self.pubs[(camera_id, stream)] = self.svc.publisher(key, m.Motion if stream == "motion" else m.Frame)
        return pub

    def run(self) -> int:
        self.svc.ready()
        worker = self.svc.worker("motion", self._step)
        window_t, window_n = time.monotonic(), 0
        while not self.svc.stop_event.wait(1.0):
            now, done = time.monotonic(), self.svc.counters["frames_processed"]
            self.svc.gauges["fps"] = (done - window_n) / (now - window_t)
            window_t, window_n = now, done
            self.svc.counters["frames_skipped"] = self.latest.replaced
            if self.motion_ms:
                values = np.fromiter(self.motion_ms, float)
                self.svc.gauges["motion_ms_mean"] = float(values.mean())
                self.svc.gauges["motion_ms_p95"] = float(np.percentile(values, 95))
        self.latest.wake()
        worker.join(timeout=2)
        return 0

    def _step(self) -> None:
        sample = self.latest.take(0.1)
        if sample is None:
            return
        header = m.decode_header(sample.attachment)
        if header is not None and header.assignee:  # a lossless frame for one consumer
            return
        frame = self.svc.decode(sample, m.Frame)
        if frame is None or (self.s.cameras and frame.camera_id not in self.s.cameras):
            return
        try:
            image = frame_image(frame)
        except m.DecodeError as exc:
            self.svc.counters["decode_errors"] += 1
            self.svc.warn.warning("jpeg", f"rejected frame {frame.camera_id}/{frame.seq}: {exc}")
            return
        self.process(frame, image)

    def process(self, frame: m.Frame, image: np.ndarray) -> None:
        t0 = time.perf_counter()
        stream, detector = self.detectors.get(frame.camera_id, (None, None))
        if detector is None or stream != frame.stream:  # a new camera run: a new background
            detector = MotionDetector(self.config)
            self.detectors[frame.camera_id] = (frame.stream, detector)
            # Both publishers now, before the work on the first frame: in tests the first
            # filtered frame, put right after its publisher was declared, was at times lost.
            self._pub(frame.camera_id, "motion")
            if self.chain is not None:
                self._pub(frame.camera_id, "filtered")
        result = detector(image)
        motion_ms = (time.perf_counter() - t0) * 1e3
        self.motion_ms.append(motion_ms)
        msg = m.Motion(
            **about_frame(frame),
            boxes=result.boxes.tolist(),
            moving_fraction=min(1.0, result.moving_fraction),
            edge_density=result.edge_density,
            motion_ms=motion_ms,
            publish_ns=time.time_ns(),
        )
        with self.svc.guard("publish"):
            self._pub(frame.camera_id, "motion").put(m.encode(msg))
        self.svc.counters["frames_processed"] += 1
        self.svc.counters["frames_moving"] += int(result.moving)
        if self.chain is not None:
            self._publish_filtered(frame, self.chain(image))

    def _publish_filtered(self, frame: m.Frame, mono: np.ndarray) -> None:
        h, w = mono.shape[:2]
        out = m.Frame(
            camera_id=frame.camera_id,
            seq=frame.seq,
            stamp_ns=frame.stamp_ns,
            width=w,
            height=h,
            encoding="mono8",
            data=mono.data.cast("B"),
            stream=frame.stream,
            publish_ns=time.time_ns(),
        )
        header = m.encode_header(m.FrameHeader(frame.seq, frame.stamp_ns, "", frame.stream))
        with self.svc.guard("publish"):
            self._pub(frame.camera_id, "filtered").put(m.encode(out), attachment=header)
        self.svc.counters["frames_filtered"] += 1

    def close(self) -> None:
        self._sub.undeclare()
        self.svc.close()


def add_arguments(parser) -> None:
    add_flags(parser, MotionSettings)


def main(args) -> int:
    s = load(MotionSettings, "motion", args)
    motion_config(s)
    filter_chain(s)  # bad flags stop here, before a session is opened
    # A downscaled frame is too little work to split: OpenCV's threads only add hand-offs
    # (0.67 against 0.76 ms of CPU per 640x480 frame here).
    cv2.setNumThreads(1)
    return serve(s, lambda session: MotionService(session, s))
