"""``visionmesh detector``: frames in, Detections out, never blocking a Zenoh callback.

Live flow: the newest frame per camera wins (older ones are counted as skipped).
Lossless flow: the detector takes part in the camera's credit protocol (shared/credits.py):
it only receives frames assigned to it, never more than its window, and asks for the next
while it works on the current one, so it is never idle while frames wait.
Either flow runs ``workers`` frames at once, each in its own thread on the one model.
"""

from __future__ import annotations

import functools
import time
from typing import Annotated, Literal

import numpy as np
import zenoh
from msgspec import Meta

from services.detector.gating import MotionGate
from services.detector.ground import GroundLocalizer, Localizers
from services.detector.layout import layout
from services.detector.localize import DepthLocalizer
from services.detector.lossless_credits import Credits, LosslessIntake, open_credit_publisher
from services.detector.model import Detector, ModelError, load_model
from services.detector.motion_gate import GateBook, GateConfig
from services.detector.publish import DetectionPublisher, PostOptions, open_detections_publisher
from services.detector.replicas import LiveIntake, ReplicaSplit, SharedFrameKey
from services.detector.workers import WorkerPool
from services.zones.spec import GroundSpec
from shared import assets
from shared.credits import DEFAULT_WINDOW
from shared.faults import fault
from shared.handlers import CameraCounts, LatestPerKey, ReplicaSet, accept_only
from shared.procs import usable_cpus
from shared.rates import RateWindow
from shared.service import Service, serve
from shared.settings import CommonSettings, UsageError, add_flags, load

UnitFloat = Annotated[float, Meta(ge=0, le=1)]


class DetectorSettings(CommonSettings, kw_only=True, forbid_unknown_fields=True):
    model: Annotated[
        str,
        Meta(
            description=(
                "ONNX model (YOLOX, Ultralytics YOLOv8/11, or end-to-end); default: YOLOX-Nano from the asset cache"
            )
        ),
    ] = ""
    assets: Annotated[str, Meta(description="assets folder (models/, videos/) used instead of the download cache")] = ""
    labels: Annotated[str, Meta(description="labels file, one name a line, when the model has none")] = ""
    score: Annotated[
        UnitFloat | None, Meta(description="score threshold (default: the model family's: YOLOX 0.3, Ultralytics 0.25)")
    ] = None
    iou: Annotated[
        UnitFloat | None,
        Meta(description="NMS IoU threshold (default: the model family's: YOLOX 0.45, Ultralytics 0.7)"),
    ] = None
    per_class_nms: Annotated[
        bool | None,
        Meta(
            description=(
                "NMS per class instead of class-agnostic (default: the model family's: YOLOX agnostic,"
                " Ultralytics per class)"
            )
        ),
    ] = None
    max_det: Annotated[int, Meta(description="most detections per frame", ge=1)] = 300
    classes: Annotated[list[str], Meta(description="keep only these class names (comma-separated)")] = []
    threads: Annotated[
        int,
        Meta(
            description="onnxruntime intra-op threads per worker (0: onnxruntime's default with"
            " one worker, else the cores shared among the workers)",
            ge=0,
            le=256,
        ),
    ] = 0
    workers: Annotated[
        int,
        Meta(
            description=(
                "frames detected at once, each in its own thread on the one model (0: lossless one per"
                " core, up to 8; live 1)"
            ),
            ge=0,
            le=64,
        ),
    ] = 0
    providers: Annotated[list[str], Meta(description="onnxruntime execution providers, in order (default: CPU)")] = []
    spinning: Annotated[
        bool, Meta(description="let onnxruntime's idle threads busy-wait (faster alone, slower on shared cores)")
    ] = True
    flow: Annotated[Literal["live", "lossless"], Meta(description="live: newest frame wins; lossless: credits")] = (
        "live"
    )
    cameras: Annotated[list[str], Meta(description="camera ids to serve (default: all)")] = []
    window: Annotated[int, Meta(description="lossless: frames asked for ahead", ge=1, le=64)] = DEFAULT_WINDOW
    credit_interval_s: Annotated[float, Meta(description="lossless: credit refresh period", gt=0)] = 0.25
    motion_gate: Annotated[
        bool,
        Meta(
            description="live: infer only frames with motion (vm/<cam>/motion), an active track,"
            " or at the keep-alive rate; see services/detector/motion_gate.py"
        ),
    ] = False
    keepalive_fps: Annotated[float, Meta(description="--motion-gate: inferences a second on a still scene", ge=0)] = 1.0
    motion_hold_s: Annotated[
        float,
        Meta(
            description="--motion-gate: infer every frame this long after a track or a confident"
            " detection (at least the tracker's lost buffer)",
            ge=0,
        ),
    ] = 1.5
    motion_wait_s: Annotated[
        float, Meta(description="--motion-gate: longest wait for a frame's Motion before inferring anyway", ge=0, le=1)
    ] = 0.05
    extrinsics: Annotated[
        list[str],
        Meta(
            description="3D: a camera's optical frame in the base frame, 'CAM=x y z qx qy qz qw' or"
            " 'CAM=x y z yaw pitch roll' (radians), in tf2 static_transform_publisher's positional"
            " order (no CAM=: every camera); default: the extrinsics in the camera's camera_info"
        ),
    ] = []
    base_frame: Annotated[str, Meta(description="3D: the frame --extrinsics map into")] = "base_link"
    ground: Annotated[
        list[GroundSpec],
        Meta(
            description="plain cameras' ground planes (the settings file's [[ground]]): positions on the"
            " floor in metres without depth (visionmesh calibrate)"
        ),
    ] = []
    depth_tolerance_ms: Annotated[
        float, Meta(description="3D: pair depth with a frame this close in time (0: half a frame period)", ge=0)
    ] = 0.0


def workers_for(s: DetectorSettings) -> int:
    """``--workers``, or the layout rule's for this flow (services/detector/layout.py)."""
    return s.workers or layout(s.flow, 1, usable_cpus())[0]


def threads_for(s: DetectorSettings) -> int | None:
    """``--threads``, or the layout rule's for this flow; None: onnxruntime's own default."""
    return s.threads or layout(s.flow, 1, usable_cpus(), workers=s.workers)[1] or None


class DetectorService:
    """The detector's Zenoh shell: it builds the parts, wires them to its subscriptions, and
    refreshes credits and gauges. The parts, each handed what it needs:

    * the intake: ``LiveIntake`` with the ``ReplicaSplit`` (replicas.py) or ``LosslessIntake``
      with the ``Credits`` (lossless_credits.py);
    * the ``MotionGate`` (gating.py), live flow with ``--motion-gate``;
    * the ``WorkerPool`` (workers.py), on the model (model.py);
    * the ``DetectionPublisher`` (publish.py), with the ``DepthLocalizer`` (localize.py).

    A live frame's path enters each part once (traced in tests/detector/test_det_path.py):
    replicas.py (the subscription's callback ``LiveIntake.offer``: on our own key, or while we
    are the only replica on the shared key (``SharedFrameKey``): ours? then the newest-wins
    slot, until a worker's ``take``: still ours?) -> gating.py (skip?) -> workers.py (prepare and
    infer) -> publish.py (post-process, put) -> localize.py (3D). The model (model.py,
    letterbox.py, decode.py) and the gate's rules (motion_gate.py) are pure cores the parts call.
    """

    def __init__(self, session: zenoh.Session, s: DetectorSettings, detector: Detector):
        self.s = s
        self.session = session
        self.svc = svc = Service(session, "detector", s)
        self.lossless = s.flow == "lossless"
        self.workers = workers_for(s)
        self._serves = accept_only(s.cameras)
        svc.info.update(
            model=detector.name,
            family=detector.family,
            flow=s.flow,
            providers=",".join(detector.session.get_providers()),
            workers=str(self.workers),
        )
        if s.motion_gate and self.lossless:
            raise UsageError("--motion-gate needs --flow live (a lossless run infers every frame)")
        self.localizer = DepthLocalizer(session, svc, s.extrinsics, s.base_frame, s.depth_tolerance_ms or None)
        counts = CameraCounts(svc.counters)  # frames_detected, frames_gate_skipped, frames_dropped
        book = GateBook(GateConfig(keepalive_fps=s.keepalive_fps, hold_s=s.motion_hold_s, wait_s=s.motion_wait_s))
        self.publisher = DetectionPublisher(
            svc,
            detector,
            post_options(s, detector),
            Localizers(self.localizer, GroundLocalizer(s.ground) if s.ground else None),
            functools.partial(open_detections_publisher, svc, self.lossless),
            on_inferred=book.on_inferred if s.motion_gate else None,
            counts=counts,
        )
        self.gate = MotionGate(svc, book, self.publisher.skipped, detector.name) if s.motion_gate else None
        self.split = ReplicaSplit(svc, ReplicaSet(svc.instance), self._ask_status, counts=counts)
        self.credits = Credits(svc, s.window, self.workers, functools.partial(open_credit_publisher, svc), self._serves)
        self.intake: LiveIntake | LosslessIntake
        if self.lossless:
            self.intake = LosslessIntake(svc, self.credits)
        else:
            self.intake = LiveIntake(svc, LatestPerKey(), self.split, self._serves, self.gate)
        self.pool = WorkerPool(
            svc,
            detector,
            self.intake,
            self.publisher,
            workers=self.workers,
            lossless=self.lossless,
            done=self.credits.done if self.lossless else None,
        )
        self.shared_key: SharedFrameKey | None = None
        self._subs = self._subscribe(session)

    def _subscribe(self, session: zenoh.Session) -> list:
        k, liveliness = self.svc.keys, session.liveliness()
        if self.lossless:  # only the frames assigned to us reach us, on a key of our own
            subs = [
                session.declare_subscriber(k.assigned_frame("*", self.svc.instance), self.intake.offer),
                liveliness.declare_subscriber(k.liveliness("camera", "*"), self.credits.on_camera, history=True),
            ]
        else:  # our own key, where the camera sends our share, and the shared key while alone
            subs = [session.declare_subscriber(k.assigned_frame("*", self.svc.instance), self.intake.offer)]
            self.shared_key = SharedFrameKey(
                self.split, lambda: session.declare_subscriber(k.frame("*"), self.intake.offer)
            )
        if self.gate is not None:
            subs += [
                session.declare_subscriber(k.motion("*"), self.gate.on_motion),
                session.declare_subscriber(k.tracks("*"), self.gate.on_tracks),
            ]
        return subs + [
            liveliness.declare_subscriber(k.liveliness("detector", "*"), self.split.on_token, history=True),
            session.declare_subscriber(k.status("detector", "*"), self.split.on_status),
        ]

    def _ask_status(self, instance: str, on_answer) -> None:
        def on_reply(reply) -> None:
            if reply.ok is not None:
                on_answer()

        self.session.get(self.svc.keys.stats("detector", instance), zenoh.handlers.Callback(on_reply), timeout=2.0)

    def run(self) -> int:
        """Start the workers, refresh credits and gauges until stopped, then join the workers."""
        self.svc.ready()
        self.pool.start()
        rate, counted = RateWindow(), self.svc.counters["frames_detected"]
        while not self.svc.stop_event.wait(self.s.credit_interval_s if self.lossless else 0.25):
            if self.lossless:
                self.credits.refresh()  # credits are states, so a lost one heals
            if self.shared_key is not None:
                self.shared_key.update()
            done = self.svc.counters["frames_detected"]
            fps, counted = rate.tick(done - counted), done
            if fps is not None:
                self.svc.gauges["fps"] = fps
                self._update_gauges()
        self.pool.join(timeout=5)
        return 0

    def _update_gauges(self) -> None:
        svc = self.svc
        self.split.update_gauges()
        # For the supervisor's watchdog: frames waiting while the work does not advance.
        svc.counters["work_done"] = svc.counters["frames_detected"]
        svc.gauges["work_waiting"] = float(self.intake.pending())
        if self.publisher.inference_ms:
            values = np.fromiter(self.publisher.inference_ms, float)
            svc.gauges["inference_ms_mean"] = float(values.mean())
            svc.gauges["inference_ms_p95"] = float(np.percentile(values, 95))
        if isinstance(self.intake, LiveIntake):
            svc.counters["frames_skipped"] = self.intake.latest.replaced
            svc.counters["frames_evicted"] = self.intake.latest.evicted
        if self.gate is not None:
            svc.counters["evicted.gate_cameras"] = self.gate.book.evicted

    def close(self) -> None:
        self.localizer.close()
        if self.shared_key is not None:
            self.shared_key.close()
        for sub in self._subs:
            sub.undeclare()
        self.svc.close()


def post_options(s: DetectorSettings, detector: Detector) -> PostOptions:
    """How the model's output becomes detections: the flags, else the model family's defaults."""
    return PostOptions.of(
        detector.defaults,
        score=s.score,
        iou=s.iou,
        per_class_nms=s.per_class_nms,
        max_det=s.max_det,
        classes=detector.class_ids_for(s.classes) if s.classes else None,
    )


def open_detector(s: DetectorSettings):
    path = s.model or str(assets.resolve("yolox_nano", s.assets or None))
    delay = fault("detector.load_delay_s")  # a slow load (an engine build) for the watchdog test
    if delay:
        time.sleep(delay)
    try:
        detector = load_model(
            path, threads=threads_for(s), providers=s.providers or None, labels=s.labels or None, spinning=s.spinning
        )
        if s.classes:
            detector.class_ids_for(s.classes)
    except (ModelError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    detector.warmup(2)
    return detector


def add_arguments(parser) -> None:
    add_flags(parser, DetectorSettings)


def main(args) -> int:
    s = load(DetectorSettings, "detector", args)
    detector = open_detector(s)
    return serve(s, lambda session: DetectorService(session, s, detector))
