"""``visionmesh detector``: frames in, Detections out, never blocking a Zenoh callback.

Live flow: the newest frame per camera wins (older ones are counted as skipped).
Lossless flow: the detector takes part in the camera's credit protocol (shared/credits.py):
it only receives frames assigned to it, never more than its window, and asks for the next
while it works on the current one, so it is never idle while frames wait.
Either flow runs ``workers`` frames at once, each in its own thread on the one model.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from typing import Annotated, Literal

import numpy as np
import zenoh
from msgspec import Meta

from services.detector.gating import MotionGating
from services.detector.layout import layout
from services.detector.localize import DepthLocalizer
from services.detector.lossless_credits import LosslessCredits
from services.detector.model import ModelError, load_model
from services.detector.replicas import ReplicaSplit
from services.detector.workers import WorkerPool
from shared import assets
from shared import messages as m
from shared.credits import DEFAULT_WINDOW, CreditGiver
from shared.faults import fault
from shared.handlers import LatestPerKey, ReplicaSet
from shared.procs import usable_cpus
from shared.service import Service, about_frame, serve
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
            " 'CAM=x y z roll pitch yaw' (as tf2 static_transform_publisher; no CAM=: every"
            " camera); default: the extrinsics in the camera's camera_info"
        ),
    ] = []
    base_frame: Annotated[str, Meta(description="3D: the frame --extrinsics map into")] = "base_link"
    depth_tolerance_ms: Annotated[
        float, Meta(description="3D: pair depth with a frame this close in time (0: half a frame period)", ge=0)
    ] = 0.0


def workers_for(s: DetectorSettings) -> int:
    """``--workers``, or the layout rule's for this flow (services/detector/layout.py)."""
    return s.workers or layout(s.flow, 1, usable_cpus())[0]


def threads_for(s: DetectorSettings) -> int | None:
    """``--threads``, or the layout rule's for this flow; None: onnxruntime's own default."""
    return s.threads or layout(s.flow, 1, usable_cpus(), workers=s.workers)[1] or None


class DetectorService(WorkerPool, LosslessCredits, ReplicaSplit, MotionGating):
    """The detector's Zenoh shell: subscriptions, publishing and stats; the worker pool, the
    credits, the replica split and the motion gate are its parts (workers.py,
    lossless_credits.py, replicas.py, gating.py)."""

    def __init__(self, session: zenoh.Session, s: DetectorSettings, detector):
        self.s = s
        self.session = session
        self.detector = detector
        self.svc = Service(session, "detector", s)
        self.gate, self._gate_subs = self._open_gate(session) if s.motion_gate else (None, [])
        self.localizer = DepthLocalizer(session, self.svc, s.extrinsics, s.base_frame, s.depth_tolerance_ms or None)
        self.class_filter = detector.class_ids_for(s.classes) if s.classes else None
        # What is not set follows the model's own family, as its own tools do (yolo predict).
        self.nms = dict(detector.defaults)
        if s.score is not None:
            self.nms["score"] = s.score
        if s.iou is not None:
            self.nms["iou"] = s.iou
        if s.per_class_nms is not None:
            self.nms["agnostic"] = not s.per_class_nms
        self.lossless = s.flow == "lossless"
        self.publishers: dict[str, zenoh.Publisher] = {}
        self.credit_pubs: dict[str, zenoh.Publisher] = {}
        self.givers: dict[str, CreditGiver] = {}
        self.givers_lock = threading.Lock()
        self.inference_ms: deque[float] = deque(maxlen=200)
        self.workers = workers_for(s)
        self.lock = threading.Lock()
        self.last_seq: dict[str, tuple[str, int]] = {}
        self.svc.info.update(
            model=detector.name,
            family=detector.family,
            flow=s.flow,
            providers=",".join(detector.session.get_providers()),
            workers=str(self.workers),
        )
        k = self.svc.keys
        if self.lossless:
            # Only the frames assigned to us reach us, on a key of our own.
            self.inbox: queue.SimpleQueue = queue.SimpleQueue()
            self._frame_sub = session.declare_subscriber(k.assigned_frame("*", self.svc.instance), self.inbox.put)
            self._camera_sub = session.liveliness().declare_subscriber(
                k.liveliness("camera", "*"), self._on_camera, history=True
            )
        else:
            self.latest = LatestPerKey()
            self._frame_sub = session.declare_subscriber(k.frame("*"), self._on_live_frame)
            self._camera_sub = None
        # Live flow splits frames by seq among the live replicas, found through liveliness:
        # no coordinator, and a join or leave rebalances at the next frame. A replica counts
        # only while it sends heartbeats: a token alone (spoofed, or a replica still loading)
        # would take a share of the frames that nobody detects.
        self.replicas = ReplicaSet(self.svc.instance)
        self._replica_subs = [
            session.liveliness().declare_subscriber(k.liveliness("detector", "*"), self._on_replica, history=True),
            session.declare_subscriber(k.status("detector", "*"), self._on_replica_status),
        ]

    def _serves(self, camera_id: str) -> bool:
        return not self.s.cameras or camera_id in self.s.cameras

    def _publish(self, frame: m.Frame, output, transform, preprocess_ms: float, inference_ms: float) -> None:
        s = self.s
        t1 = time.perf_counter()
        result = self.detector.postprocess(
            output,
            transform,
            score=self.nms["score"],
            iou=self.nms["iou"],
            agnostic=self.nms["agnostic"],
            max_det=s.max_det,
            classes=self.class_filter,
        )
        t2 = time.perf_counter()
        self.inference_ms.append(inference_ms)
        if self.gate is not None:
            self.gate.on_inferred(frame.camera_id, frame.stamp_ns, float(result.scores.max(initial=0.0)))
        detections = [
            m.Detection(class_id=int(c), label=result.label(int(c)), score=float(sc), box=[float(v) for v in box])
            for box, sc, c in zip(result.boxes.tolist(), result.scores.tolist(), result.class_ids.tolist())
        ]
        self._publish_detections(frame, detections, preprocess_ms, inference_ms, (t2 - t1) * 1e3)

    def _publish_detections(
        self,
        frame: m.Frame,
        detections: list[m.Detection],
        preprocess_ms: float,
        inference_ms: float,
        postprocess_ms: float,
    ) -> None:
        msg = m.Detections(
            **about_frame(frame),
            model=self.detector.name,
            instance=self.svc.instance,
            preprocess_ms=preprocess_ms,
            inference_ms=inference_ms,
            postprocess_ms=postprocess_ms,
            publish_ns=time.time_ns(),
            frame_read_ns=frame.read_ns,
            detections=detections,
        )
        self.localizer.fill(msg)  # 3D where the camera sends depth (services/detector/localize.py)
        payload = m.encode(msg)
        with self.lock:  # workers publish in turn: one publisher per camera, exact counters
            pub = self.publishers.get(frame.camera_id)
            if pub is None:
                pub = self.publishers[frame.camera_id] = self.svc.publisher(
                    self.svc.keys.detections(frame.camera_id), m.Detections, lossless=self.lossless
                )
            with self.svc.guard("publish"):
                pub.put(payload)
            self.svc.counters["frames_detected"] += 1

    def _update_gauges(self) -> None:
        now = time.monotonic()
        self.svc.gauges["replicas"] = len(self.replicas.members(now))
        self.svc.counters["replicas_silent"] = self.replicas.silent(now)
        # For the supervisor's watchdog: frames waiting while the work does not advance.
        self.svc.counters["work_done"] = self.svc.counters["frames_detected"]
        with self.givers_lock:
            held = sum(g.holding for g in self.givers.values())
        self.svc.gauges["work_waiting"] = float(held if self.lossless else self.latest.pending())
        if self.inference_ms:
            values = np.fromiter(self.inference_ms, float)
            self.svc.gauges["inference_ms_mean"] = float(values.mean())
            self.svc.gauges["inference_ms_p95"] = float(np.percentile(values, 95))
        if not self.lossless:
            self.svc.counters["frames_skipped"] = self.latest.replaced
            self.svc.counters["frames_evicted"] = self.latest.evicted

    def close(self) -> None:
        self.localizer.close()
        self._frame_sub.undeclare()
        for sub in self._gate_subs:
            sub.undeclare()
        for sub in self._replica_subs:
            sub.undeclare()
        if self._camera_sub is not None:
            self._camera_sub.undeclare()
        self.svc.close()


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
