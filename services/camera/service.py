"""``visionmesh camera``: read a source and publish Frames, live or lossless."""

from __future__ import annotations

import math
import secrets
import time
from pathlib import Path
from typing import Annotated, Literal

import cv2
import msgspec
import numpy as np
import zenoh
from msgspec import Meta

from services.camera.live_replicas import LiveRouter, open_live_router
from services.camera.lossless import EXIT_NO_CONSUMER, LosslessSender, ResumeState
from services.camera.rgbd_publish import RGBDPublisher, parse_camera_info, parse_extrinsics
from services.camera.snapshots import Snapshots
from services.sources.media_time import MediaTime
from services.sources.physical import MAX_SIDE, checked_intrinsics
from services.sources.read_faults import ReadFaults
from services.sources.rejects import Rejected
from services.sources.rgbd import intrinsics_from
from services.sources.source import (
    EndOfStream,
    SourceError,
    open_source,
    redact,
    sleep_until,
)
from shared import assets, keys
from shared import messages as m
from shared.checks import check_fps, check_writable_file
from shared.clock import HostClock, host_clock
from shared.frames import MAX_PIXELS
from shared.rates import RateWindow
from shared.service import Service, serve
from shared.settings import CommonSettings, UsageError, add_flags, load


class CameraSettings(CommonSettings, kw_only=True, forbid_unknown_fields=True):
    camera_id: Annotated[str, Meta(description="camera id, the <camera> chunk of its keys")] = "cam0"
    source: Annotated[
        str,
        Meta(
            description="video file, image folder, webcam (0, /dev/video0), rtsp:// or http:// URL,"
            " 'synthetic[:WxH]', or 'demo' (the demo video)"
        ),
    ] = "demo"
    assets: Annotated[str, Meta(description="assets folder (models/, videos/) used instead of the download cache")] = ""
    fps: Annotated[
        float | None,
        Meta(
            description="publish rate; default: the source's own in live flow, as fast as"
            " credits allow in lossless flow (also --fps 0)"
        ),
    ] = None
    flow: Annotated[
        Literal["live", "lossless"],
        Meta(
            description=(
                "live: paced, consumers take the newest frame; lossless: every frame processed once, paced"
                " by consumer credits"
            )
        ),
    ] = "live"
    loop: Annotated[bool, Meta(description="start files and folders again at their end")] = True
    resize: Annotated[str, Meta(description="resize frames to WxH before publishing (empty: keep)")] = ""
    encoding: Annotated[Literal["bgr8", "jpeg"], Meta(description="frame encoding on the wire")] = "bgr8"
    jpeg_quality: Annotated[int, Meta(description="JPEG quality when --encoding jpeg", ge=1, le=100)] = 90
    start_frame: Annotated[int, Meta(description="first frame of a file or folder to publish", ge=0)] = 0
    end_frame: Annotated[int, Meta(description="stop before this frame of a file or folder (-1: its end)", ge=-1)] = -1
    max_frames: Annotated[int, Meta(description="stop after publishing this many frames (0: no limit)", ge=0)] = 0
    credit_timeout_s: Annotated[float, Meta(description="forget a consumer whose credits stop for this long", gt=0)] = (
        2.0
    )
    frame_deadline_s: Annotated[
        float,
        Meta(
            description="lossless: hand a frame to another consumer when it is not done"
            " within this long, or 5x the consumer's service time if longer",
            gt=0,
        ),
    ] = 2.0
    no_consumer_timeout_s: Annotated[
        float, Meta(description="lossless: give up (exit 3) when no detector takes frames for this long", gt=0)
    ] = 60.0
    retire_on: Annotated[
        Literal["auto", "tracker", "detector"],
        Meta(
            description="lossless: what frees a frame: the"
            " tracker's acknowledgement, a detector's done, or (auto) the tracker's once one"
            " is seen"
        ),
    ] = "auto"
    state_dir: Annotated[
        str,
        Meta(description="lossless: keep the run's position here, so that a restarted camera resumes it ('' for none)"),
    ] = ""
    end_wait_s: Annotated[
        float,
        Meta(
            description=(
                "lossless: after the end of stream, wait this long at most for the tracker to end the run's tracks"
            ),
            gt=0,
        ),
    ] = 30.0
    reconnect_max_s: Annotated[float, Meta(description="longest wait between reconnects of a stream", gt=0)] = 10.0
    camera_info: Annotated[
        str | dict[str, float | str | list[float]],
        Meta(
            description="intrinsics published on camera_info:"
            " 'fx fy cx cy [k1 k2 p1 p2 [k3 [k4 k5 k6]]]', or a table/JSON with fx, fy, cx, cy,"
            " distortion_model, d, width, height (default: the source's own, if any)"
        ),
    ] = ""
    extrinsics: Annotated[
        str,
        Meta(
            description="the optical frame's pose in --base-frame, 'x y z qx qy qz qw' or 'x y z yaw pitch roll'"
            " (radians), in tf2 static_transform_publisher's positional order"
        ),
    ] = ""
    base_frame: Annotated[str, Meta(description="the frame --extrinsics map into")] = "base_link"


HEADER_ENCODING = m.FrameHeader.WIRE_ENCODING
"""What ``<prefix>/<camera>/header`` carries: a FrameHeader alone (it said Frame, #29)."""
MAX_WAIT_S = 86_400.0
"""The longest any of the camera's waits and timeouts may be set to (a day)."""


def validate(s: CameraSettings) -> None:
    """Every flag checked before anything is opened: a UsageError (one line, exit 2) naming it."""
    try:
        keys.check_camera_id(s.camera_id)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    check_fps(s.fps)
    if s.fps == 0 and s.flow != "lossless":
        raise UsageError("invalid setting fps: 0 (as fast as possible) needs --flow lossless")
    resize_of(s.resize)
    if 0 <= s.end_frame <= s.start_frame:
        raise UsageError(f"invalid setting end_frame: {s.end_frame} is not after start_frame {s.start_frame}")
    for name in ("credit_timeout_s", "frame_deadline_s", "no_consumer_timeout_s", "end_wait_s", "reconnect_max_s"):
        value = getattr(s, name)
        if not math.isfinite(value) or value > MAX_WAIT_S:
            raise UsageError(f"invalid setting {name}: {value:g} must be a number of seconds up to {MAX_WAIT_S:g}")
    check_geometry(s)
    if s.flow == "lossless" and s.state_dir:
        check_writable_file(str(Path(s.state_dir) / f"camera-{s.camera_id}.state"), "state_dir")


def resize_of(text: str) -> tuple[int, int] | None:
    """The ``--resize`` size, checked against the largest frame consumers decode."""
    if not text:
        return None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"invalid setting resize: {text!r}, expected WxH") from None
    if w <= 0 or h <= 0 or max(w, h) > MAX_SIDE or w * h > MAX_PIXELS:
        raise UsageError(
            f"invalid setting resize: {text!r}: each side 1-{MAX_SIDE}, at most {MAX_PIXELS} pixels"
            f" ({MAX_PIXELS // 4096}x4096)"
        )
    return w, h


def check_geometry(s: CameraSettings) -> None:
    """--camera-info finite and physically possible (as the ros2 boundary checks a robot's),
    --extrinsics a transform."""
    table = parse_camera_info(s.camera_info)
    if table is not None:
        try:
            width, height = int(table.get("width", 640)), int(table.get("height", 480))
            intr = intrinsics_from(table, width, height)
            checked_intrinsics(intr, "settings")
        except Rejected as exc:
            raise UsageError(f"invalid setting camera_info: {exc.detail}") from None
        except (TypeError, ValueError) as exc:
            raise UsageError(f"invalid setting camera_info: {exc}") from None
    parse_extrinsics(s.extrinsics, s.base_frame, f"{s.camera_id}_optical_frame")


def source_spec(s: CameraSettings) -> str:
    return assets.resolve_source(s.source, s.assets)


class Camera:
    def __init__(self, session: zenoh.Session, s: CameraSettings, source, clock: HostClock | None = None):
        self.s = s
        self.source = source
        self.svc = Service(session, "camera", msgspec.structs.replace(s, instance=s.instance or s.camera_id))
        self.lossless = s.flow == "lossless"
        if hasattr(source, "realtime"):  # a recording paces itself by its stamps, in live flow only
            source.realtime = not self.lossless
        self.clock = clock or host_clock()
        self.media = MediaTime(source, self.clock, s.start_frame, None if self.lossless else s.fps)
        """Each frame's time: the source's own where it has one, else the host clock (docs/time.md)."""
        self._read_monotonic_ns = time.monotonic_ns()
        self.resume = ResumeState(s.state_dir if self.lossless else "", s.camera_id, s.source)
        saved = self.resume.load()
        self.stream = saved["stream"] if saved else secrets.token_hex(4)
        self.run_start_ns = saved["run_start_ns"] if saved else self.clock.now_ns()
        self.seq = saved["retired_below"] if saved else 0
        self.read_index = 0
        self.made = self.seq
        """Frames made in all runs (a loop starts seq again): what --max-frames counts."""
        self.run_over = False
        """Lossless, looping: the source reached its end; the next run starts once all are retired."""
        self.faults = ReadFaults(self.svc, source, s.reconnect_max_s, self.sleep_until)
        self.size = resize_of(s.resize)
        k = self.svc.keys
        # Live-flow semantics as Service.publisher gives them (express, drop rather than queue),
        # with the FrameHeader's own encoding: it is no Message, so not declared through it.
        self.header_pub = session.declare_publisher(
            k.header(s.camera_id),
            encoding=zenoh.Encoding(HEADER_ENCODING),
            express=True,
            reliability=zenoh.Reliability.RELIABLE,
            congestion_control=zenoh.CongestionControl.DROP,
        )
        self.svc.info.update(camera_id=s.camera_id, source=redact(s.source), flow=s.flow, stream=self.stream)
        if source.info.frame_count is not None:
            source.seek(s.start_frame + self.seq)
            self.read_index = s.start_frame + self.seq
        if saved:
            self.svc.counters["resumed_at"] = self.seq
            self.svc.log.info("resuming run %s at frame %d", self.stream, self.seq)
        self.sender = LosslessSender(self, session, self.resume) if self.lossless else None
        self.pub = None if self.lossless else self.svc.publisher(k.frame(s.camera_id), m.Frame)
        self.router: LiveRouter | None = None
        """Live flow: each frame on its detector replica's key (services/camera/live_replicas.py)."""
        if self.pub is not None:
            self.router = open_live_router(session, self.svc, s.camera_id, self.pub)
        self.snapshots = Snapshots(
            session, k.snapshot(s.camera_id), self.svc, self.sender.held_frame if self.sender else None
        )
        self.rgbd = RGBDPublisher(self.svc, s, source)

    # -- reading -------------------------------------------------------------------------------
    def sleep_until(self, deadline: float) -> bool:
        return sleep_until(deadline, self.svc.stop_event)

    def _finite_limit_reached(self) -> bool:
        s = self.s
        return bool(s.max_frames and self.made >= s.max_frames)

    def read(self) -> np.ndarray | None:
        """The next image, or None at the end of the source (or of its run, when looping)."""
        s, src = self.s, self.source
        self.faults.start()
        while not self.svc.stop_event.is_set():
            if self._finite_limit_reached():
                return None
            try:
                if s.end_frame >= 0 and self.read_index >= s.end_frame:
                    raise EndOfStream
                img = src.read()
                self._read_monotonic_ns = time.monotonic_ns()  # when it came: a live image's time
                self.read_index += 1
                self.faults.mirror()
                return img
            except Rejected as exc:  # dropped at the source's boundary: the next one (a refused
                self.faults.rejected(exc)  # record has no index: seek and seqs count frames)
            except EndOfStream:
                # A loop that yields nothing (start past the end) would spin: end instead.
                if not s.loop or src.info.frame_count is None or self.read_index == s.start_frame:
                    return None
                if self.sender is not None:  # lossless: the run ends here; next_run() once all retired
                    self.run_over = True
                    return None
                self.next_run()
            except SourceError as exc:
                if self.faults.failed(exc):
                    return None
        return None

    def next_run(self) -> None:
        """A looping source starts a new run at each loop: seqs, media time and counts start again."""
        self.source.seek(self.s.start_frame)
        self.read_index = self.s.start_frame
        self.run_over = False
        self.svc.counters["loops"] += 1
        self.stream = secrets.token_hex(4)
        self.run_start_ns = self.clock.now_ns()
        self.seq = 0
        self.svc.info["stream"] = self.stream

    def _stamp(self) -> int:
        """The media time of the image read last; its skew from the host clock goes in Status."""
        stamp = self.media.stamp(self.read_index - 1 - self.s.start_frame, self._read_monotonic_ns, self.run_start_ns)
        self.svc.gauges["clock_skew_ms"] = stamp.skew_ms
        self.svc.info["clock"] = stamp.clock
        self.svc.info["clock_mapping"] = f"realtime = monotonic + {self.clock.offset_ns} ns"
        return stamp.stamp_ns

    def make_frame(self, img: np.ndarray) -> m.Frame:
        read_ns = time.time_ns()
        if self.size is not None and (img.shape[1], img.shape[0]) != self.size:
            img = cv2.resize(img, self.size, interpolation=cv2.INTER_AREA)
        h, w = img.shape[:2]
        enc: Literal["bgr8", "jpeg"] = self.s.encoding
        if enc == "jpeg":
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.s.jpeg_quality])
            data = memoryview(buf.tobytes())
        else:
            data = np.ascontiguousarray(img).data.cast("B")
        frame = m.Frame(
            camera_id=self.s.camera_id,
            seq=self.seq,
            stamp_ns=self._stamp(),
            width=w,
            height=h,
            encoding=enc,
            data=data,
            stream=self.stream,
            read_ns=read_ns,
        )
        self.seq += 1
        self.made += 1
        self.rgbd.on_frame(frame)  # its depth and camera_info first (services/camera/rgbd_publish.py)
        return frame

    def publish(self, frame: m.Frame, *pubs) -> None:
        """``frame`` on each of ``pubs`` (encoded once), its header on ``<camera>/header``."""
        frame.publish_ns = time.time_ns()
        header = m.encode_header(m.FrameHeader(frame.seq, frame.stamp_ns, frame.assignee, frame.stream, frame.read_ns))
        with self.svc.guard("publish"):
            payload = m.encode(frame)
            for pub in pubs:
                pub.put(payload, attachment=header)
            self.header_pub.put(header)
            self.svc.counters["frames_published"] += 1
        self.snapshots.add(frame)

    # -- the two flows ---------------------------------------------------------------------------
    def run(self) -> int:
        self.svc.ready()
        started = time.monotonic()
        try:
            if self.sender is not None:
                if not self.sender.run():
                    self.svc.state = "error"
                    self.svc.info["last_error"] = "no detector took frames"
                    self.svc.publish_status()
                    return EXIT_NO_CONSUMER
            else:
                self._run_live()
        finally:
            elapsed = max(time.monotonic() - started, 1e-6)
            self.svc.gauges["fps"] = self.svc.counters["frames_published"] / elapsed
        if self.svc.stop_event.is_set():
            return 0
        return self._end_of_stream()

    def _run_live(self) -> None:
        src = self.source
        fps = self.s.fps or src.info.fps
        paced = src.info.kind in ("file", "folder", "synthetic") or self.s.fps is not None
        period = 1.0 / fps
        next_t = time.monotonic()
        rate = RateWindow()
        while not self.svc.stop_event.is_set():
            img = self.read()
            if img is None:
                return
            if paced:
                if self.sleep_until(next_t):
                    return
                # Behind by more than a frame (slow read): restart the schedule, don't burst.
                now = time.monotonic()
                next_t = next_t + period if now - next_t < period else now + period
            frame = self.make_frame(img)
            self.publish(frame, *(self.router.targets(frame.seq) if self.router else [self.pub]))
            fps_now = rate.tick()
            if fps_now is not None:
                self.svc.gauges["fps"] = fps_now

    def _end_of_stream(self) -> int:
        if self.svc.state == "error":
            self.svc.log.error("stopped: %s", self.svc.info.get("last_error", "source error"))
            self.svc.publish_status()
            return 1
        self.svc.state = "end_of_stream"
        self.svc.info["last_seq"] = str(self.seq - 1)
        self.svc.info["frames"] = str(self.seq)
        self.svc.log.info("end of stream after %d frames", self.seq)
        # Say it a few times: late subscribers (the monitor) read it from the heartbeat too.
        for _ in range(3):
            self.svc.publish_status()
            if self.svc.stop_event.wait(0.2):
                break
        if self.sender is not None:
            self.sender.wait_ended(self.s.end_wait_s)
            self.resume.clear()
        return 0

    def close(self) -> None:
        if self.sender is not None:
            self.sender.close()
        if self.router is not None:
            self.router.close()
        self.snapshots.close()
        self.svc.close()
        self.source.close()


def add_arguments(parser) -> None:
    add_flags(parser, CameraSettings)


def main(args) -> int:
    return run(load(CameraSettings, "camera", args))


def run(s: CameraSettings) -> int:
    validate(s)
    source = open_source(source_spec(s), offline_ok=True)  # a live stream offline at start: retried
    return serve(s, lambda session: Camera(session, s, source))
