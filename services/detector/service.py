"""``visionmesh detector``: frames in, Detections out, never blocking a Zenoh callback.

Live flow: the newest frame per camera wins (older ones are counted as skipped).
Lossless flow: the detector takes part in the camera's credit protocol (shared/credits.py):
it only receives frames assigned to it, never more than its window, and asks for the next
while it works on the current one, so it is never idle while frames wait.
Either flow runs ``workers`` frames at once, each in its own thread on the one model.
"""

from __future__ import annotations

import functools
import queue
import threading
import time
from collections import deque
from typing import Annotated, Literal

import numpy as np
import zenoh
from msgspec import Meta

from services.detector.layout import layout
from services.detector.localize import DepthLocalizer
from services.detector.model import ModelError, load_model
from services.detector.motion_gate import GateBook, GateConfig, skip_counter, skipped_detections
from shared import assets
from shared import messages as m
from shared.credits import DEFAULT_WINDOW, CreditGiver
from shared.faults import fault
from shared.frames import frame_image
from shared.handlers import LatestPerKey, ReplicaSet
from shared.procs import usable_cpus
from shared.rates import RateWindow
from shared.service import Service, about_frame, serve
from shared.settings import CommonSettings, UsageError, add_flags, doc, load

UnitFloat = Annotated[float, Meta(ge=0, le=1)]


class DetectorSettings(CommonSettings, kw_only=True, forbid_unknown_fields=True):
    model: doc(
        str, "ONNX model (YOLOX, Ultralytics YOLOv8/11, or end-to-end); default: YOLOX-Nano from the asset cache"
    ) = ""
    assets: doc(str, "assets folder (models/, videos/) used instead of the download cache") = ""
    labels: doc(str, "labels file, one name a line, when the model has none") = ""
    score: doc(UnitFloat | None, "score threshold (default: the model family's: YOLOX 0.3, Ultralytics 0.25)") = None
    iou: doc(UnitFloat | None, "NMS IoU threshold (default: the model family's: YOLOX 0.45, Ultralytics 0.7)") = None
    per_class_nms: doc(
        bool | None,
        "NMS per class instead of class-agnostic (default: the model family's: YOLOX agnostic, Ultralytics per class)",
    ) = None
    max_det: doc(int, "most detections per frame", ge=1) = 300
    classes: doc(list[str], "keep only these class names (comma-separated)") = []
    threads: doc(
        int,
        "onnxruntime intra-op threads per worker (0: onnxruntime's default with"
        " one worker, else the cores shared among the workers)",
        ge=0,
        le=256,
    ) = 0
    workers: doc(
        int,
        "frames detected at once, each in its own thread on the one model (0: lossless one per core, up to 8; live 1)",
        ge=0,
        le=64,
    ) = 0
    providers: doc(list[str], "onnxruntime execution providers, in order (default: CPU)") = []
    spinning: doc(bool, "let onnxruntime's idle threads busy-wait (faster alone, slower on shared cores)") = True
    flow: doc(Literal["live", "lossless"], "live: newest frame wins; lossless: credits") = "live"
    cameras: doc(list[str], "camera ids to serve (default: all)") = []
    window: doc(int, "lossless: frames asked for ahead", ge=1, le=64) = DEFAULT_WINDOW
    credit_interval_s: doc(float, "lossless: credit refresh period", gt=0) = 0.25
    motion_gate: doc(
        bool,
        "live: infer only frames with motion (vm/<cam>/motion), an active track,"
        " or at the keep-alive rate; see services/detector/motion_gate.py",
    ) = False
    keepalive_fps: doc(float, "--motion-gate: inferences a second on a still scene", ge=0) = 1.0
    motion_hold_s: doc(
        float,
        "--motion-gate: infer every frame this long after a track or a confident"
        " detection (at least the tracker's lost buffer)",
        ge=0,
    ) = 1.5
    motion_wait_s: doc(
        float, "--motion-gate: longest wait for a frame's Motion before inferring anyway", ge=0, le=1
    ) = 0.05
    extrinsics: doc(
        list[str],
        "3D: a camera's optical frame in the base frame, 'CAM=x y z qx qy qz qw' or"
        " 'CAM=x y z roll pitch yaw' (as tf2 static_transform_publisher; no CAM=: every"
        " camera); default: the extrinsics in the camera's camera_info",
    ) = []
    base_frame: doc(str, "3D: the frame --extrinsics map into") = "base_link"
    depth_tolerance_ms: doc(float, "3D: pair depth with a frame this close in time (0: half a frame period)", ge=0) = (
        0.0
    )


def workers_for(s: DetectorSettings) -> int:
    """``--workers``, or the layout rule's for this flow (services/detector/layout.py)."""
    return s.workers or layout(s.flow, 1, usable_cpus())[0]


def threads_for(s: DetectorSettings) -> int | None:
    """``--threads``, or the layout rule's for this flow; None: onnxruntime's own default."""
    return s.threads or layout(s.flow, 1, usable_cpus(), workers=s.workers)[1] or None


class DetectorService:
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

    def _open_gate(self, session: zenoh.Session):
        """--motion-gate: the gate's book, fed by Motion and Tracks (the callbacks only record)."""
        if self.s.flow == "lossless":
            raise UsageError("--motion-gate needs --flow live (a lossless run infers every frame)")
        s, k = self.s, self.svc.keys
        book = GateBook(GateConfig(keepalive_fps=s.keepalive_fps, hold_s=s.motion_hold_s, wait_s=s.motion_wait_s))

        def on_motion(sample: zenoh.Sample) -> None:
            if (msg := self.svc.decode(sample, m.Motion)) is not None:
                book.on_motion(msg, time.monotonic())

        def on_tracks(sample: zenoh.Sample) -> None:
            if (msg := self.svc.decode(sample, m.Tracks)) is not None:
                book.on_tracks(msg)

        return book, [
            session.declare_subscriber(k.motion("*"), on_motion),
            session.declare_subscriber(k.tracks("*"), on_tracks),
        ]

    def _gate_skips(self, sample: zenoh.Sample) -> bool:
        """--motion-gate, before any pixel is copied: skip this frame? A skipped one is published
        as such, for the tracker to predict through, and counted per camera."""
        header = m.decode_header(sample.attachment)
        try:
            camera_id = self.svc.keys.parse(sample.key_expr)[0]
        except ValueError:
            return False
        if header is None or not self._serves(camera_id) or not self._mine(header.seq):
            return False  # the usual path counts and drops it
        reason, info = self.gate.decide(camera_id, header, time.monotonic())
        if reason is not None:
            self.svc.counters[f"gate_{reason}"] += 1
            return False
        msg = skipped_detections(camera_id, header, info.size, self.detector.name, self.svc.instance, time.time_ns())
        self._count_dropped(msg)  # it names the frame's camera, stream and seq
        with self.lock:
            pub = self.publishers.get(camera_id)
            if pub is None:
                pub = self.publishers[camera_id] = self.svc.publisher(self.svc.keys.detections(camera_id), m.Detections)
            pub.put(m.encode(msg))
            self.svc.counters[skip_counter(camera_id)] += 1
        return True

    def _on_replica(self, sample: zenoh.Sample) -> None:
        try:
            _, instance = self.svc.keys.parse_service(sample.key_expr)
        except ValueError:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        self.replicas.on_token(instance, alive, time.monotonic())
        if alive and instance != self.svc.instance:
            # Its Status now rather than at its next heartbeat (up to a second): a replica that
            # answers is a real one, and both sides agree on the split before the first frame.
            def on_reply(reply) -> None:
                if reply.ok is not None:
                    self.replicas.on_heartbeat(instance, time.monotonic())

            with self.svc.guard("replica_query"):
                self.session.get(
                    self.svc.keys.stats("detector", instance), zenoh.handlers.Callback(on_reply), timeout=2.0
                )

    def _on_replica_status(self, sample: zenoh.Sample) -> None:
        try:
            _, instance = self.svc.keys.parse_service(sample.key_expr)
        except ValueError:
            return
        self.replicas.on_heartbeat(instance, time.monotonic())

    def _mine(self, seq: int) -> bool:
        return self.replicas.owns(seq, time.monotonic())

    def _on_live_frame(self, sample: zenoh.Sample) -> None:
        """Live: frames of other replicas are dropped here, from the attachment, before they
        can take the newest-wins slot from one of ours."""
        header = m.decode_header(sample.attachment)
        if header is not None and not self._mine(header.seq):
            self.svc.counters["frames_for_other_replicas"] += 1
            return
        self.latest(sample)

    def _serves(self, camera_id: str) -> bool:
        return not self.s.cameras or camera_id in self.s.cameras

    # -- callbacks -----------------------------------------------------------------------------
    def _on_camera(self, sample: zenoh.Sample) -> None:
        try:
            _, camera_id = self.svc.keys.parse_service(sample.key_expr)
        except ValueError:
            return
        if not self._serves(camera_id):
            return
        with self.givers_lock:
            if sample.kind == zenoh.SampleKind.PUT and camera_id not in self.givers:
                self._add_camera(camera_id)
            elif sample.kind == zenoh.SampleKind.DELETE:
                self.givers.pop(camera_id, None)
                self.credit_pubs.pop(camera_id, None)
        self._send_credits()

    def _add_camera(self, camera_id: str) -> CreditGiver:
        """Under givers_lock: start giving credits to a camera."""
        # Each worker needs a frame in hand and one on its way.
        window = max(self.s.window, self.workers + 1)
        giver = self.givers[camera_id] = CreditGiver(camera_id, self.svc.instance, window, workers=self.workers)
        self.credit_pubs[camera_id] = self.svc.publisher(self.svc.keys.credit(camera_id), m.Credit, express=True)
        return giver

    def _send_credits(self, only: str | None = None) -> None:
        with self.givers_lock:
            for camera_id, giver in self.givers.items():
                if only is None or camera_id == only:
                    self.credit_pubs[camera_id].put(m.encode(giver.credit()))

    # -- work ----------------------------------------------------------------------------------
    def _next_sample(self, timeout: float):
        if self.lossless:
            try:
                return self.inbox.get(timeout=timeout)
            except queue.Empty:
                return None
        return self.latest.take(timeout)

    def run(self) -> int:
        self.svc.ready()
        n = self.workers
        if self.lossless:
            # Frames wait in line anyway: one thread prepares the next while the workers run
            # the model (onnxruntime releases the GIL). A tensor goes back to the free list
            # once the model is done with it: n in the model, one queued, one being filled.
            free: queue.SimpleQueue = queue.SimpleQueue()
            for _ in range(n + 2):
                free.put(self.detector.preprocessor())
            ready: queue.SimpleQueue = queue.SimpleQueue()
            threads = [threading.Thread(target=self._prepare_loop, args=(free, ready), name="prepare")]
            threads += [
                threading.Thread(target=self._lossless_worker, args=(free, ready), name=f"detect-{i}") for i in range(n)
            ]
        else:
            # Live: never prefetch, or a frame would wait a whole inference before its turn.
            threads = [threading.Thread(target=self._live_worker, name=f"detect-{i}") for i in range(n)]
        for t in threads:
            t.daemon = True
            t.start()
        rate, counted = RateWindow(), self.svc.counters["frames_detected"]
        while not self.svc.stop_event.wait(self.s.credit_interval_s if self.lossless else 0.25):
            if self.lossless:
                self._send_credits()  # a refresh: credits are states, so a lost one heals
            done = self.svc.counters["frames_detected"]
            fps, counted = rate.tick(done - counted), done
            if fps is not None:
                self.svc.gauges["fps"] = fps
                self._update_gauges()
        for t in threads:
            t.join(timeout=5)
        return 0

    def _live_worker(self) -> None:
        letterbox = self.detector.preprocessor()
        while not self.svc.stop_event.is_set():
            job = self._prepare(self._take(0.05), letterbox)
            if job is not None:
                self._finish(*job)

    def _prepare_loop(self, free: queue.SimpleQueue, ready: queue.SimpleQueue) -> None:
        letterbox = None
        while not self.svc.stop_event.is_set():
            if letterbox is None:  # a free tensor first, so no frame is held while we wait
                try:
                    letterbox = free.get(timeout=0.05)
                except queue.Empty:
                    continue
            job = self._prepare(self._take(0.05), letterbox)
            if job is not None:
                ready.put((letterbox, job))
                letterbox = None

    def _lossless_worker(self, free: queue.SimpleQueue, ready: queue.SimpleQueue) -> None:
        while not self.svc.stop_event.is_set():
            try:
                letterbox, job = ready.get(timeout=0.05)
            except queue.Empty:
                continue
            self._finish(*job, release=functools.partial(free.put, letterbox))

    def _take(self, timeout: float) -> m.Frame | None:
        """The next frame this replica should detect, or None."""
        sample = self._next_sample(timeout)
        if sample is None:
            return None
        if self.gate is not None and self._gate_skips(sample):
            return None
        frame = self.svc.decode(sample, m.Frame)
        if frame is None or not self._serves(frame.camera_id):
            return None
        if not self.lossless:
            if not self._mine(frame.seq):  # the split changed since the callback's check
                self.svc.counters["frames_for_other_replicas"] += 1
                return None
            self._count_dropped(frame)
        else:
            with self.givers_lock:
                giver = self.givers.get(frame.camera_id)
                if giver is None:  # frames before the camera's token reached us
                    giver = self._add_camera(frame.camera_id)
                giver.on_frame(frame.stream, frame.seq)
        return frame

    def _prepare(self, frame: m.Frame | None, letterbox):
        """Pixels into the model's input tensor: (frame, tensor, transform, preprocess_ms)."""
        if frame is None:
            return None
        t0 = time.perf_counter()
        try:
            tensor, transform = letterbox(frame_image(frame))
        except m.DecodeError as exc:
            self.svc.counters["decode_errors"] += 1
            self.svc.warn.warning("jpeg", f"rejected frame {frame.camera_id}/{frame.seq}: {exc}")
            if self.lossless:  # the tracker waits for every seq: say there is nothing in it
                self._publish_detections(frame, [], 0.0, 0.0, 0.0)
            self._done(frame)
            return None
        return frame, tensor, transform, (time.perf_counter() - t0) * 1e3

    def _finish(self, frame: m.Frame, tensor, transform, preprocess_ms: float, release=None) -> None:
        """Detect and publish; ``release()`` hands the input tensor back once the model is done."""
        slow = fault("detector.slow_ms")  # a slower machine, for the determinism test
        if slow:
            time.sleep(slow / 1e3)
        stall = fault("detector.stall_after")
        if stall is not None and self.svc.counters["frames_detected"] >= stall:
            self.svc.log.warning("fault: worker stalls (the heartbeat goes on)")
            self.svc.stop_event.wait()  # a worker stuck for good, e.g. in a driver call
        try:
            try:
                t0 = time.perf_counter()
                output = self.detector.infer(tensor)
                inference_ms = (time.perf_counter() - t0) * 1e3
            finally:
                if release is not None:
                    release()
            self._publish(frame, output, transform, preprocess_ms, inference_ms)
        except Exception as exc:  # a frame that breaks the model must not stop the service
            with self.lock:
                self.svc.counters["handler_errors"] += 1
            self.svc.warn.warning("process", f"frame {frame.camera_id}/{frame.seq} failed: {exc!r}")
        self._done(frame)

    def _done(self, frame: m.Frame) -> None:
        if self.lossless:
            with self.givers_lock:
                giver = self.givers.get(frame.camera_id)
                if giver is not None:
                    giver.on_done(frame.seq)
            self._send_credits(frame.camera_id)

    def _count_dropped(self, frame: m.Frame) -> None:
        """Live flow: frames of ours between two we detected were dropped (skipped or lost)."""
        prev = self.last_seq.get(frame.camera_id)
        if prev is not None and prev[0] == frame.stream and frame.seq > prev[1]:
            self.svc.counters["frames_dropped"] += max(
                0, (frame.seq - prev[1]) // len(self.replicas.members(time.monotonic())) - 1
            )
        self.last_seq[frame.camera_id] = (frame.stream, frame.seq)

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
