"""``visionmesh ros2``: the pipeline's results as ROS 2 topics, over the robot's own Zenoh.

A Zenoh peer of the pipeline (``-e``) with a second session to the robot's ``rmw_zenohd``
(``--robot``; or ROS on the one session when ``-e`` reaches the robot too). For each
camera (all, or those named) it publishes ``/<cam>/detections`` and ``/<cam>/tracks``
(vision_msgs/Detection2DArray), ``/<cam>/annotations`` (foxglove_msgs/ImageAnnotations) and
``/<cam>/image_raw`` / ``/<cam>/image_raw/compressed``, each only while a ROS subscriber matches:
frames are not even subscribed to while nobody watches an image topic. When depth appears (the
camera's first ``vm/<cam>/camera_info``) it advertises ``/<cam>/detections_3d``, ``/<cam>/tracks_3d``
(vision_msgs/Detection3DArray), ``/<cam>/camera_info`` and the cameras' static transforms on
``/tf_static`` (services/ros2/spatial.py); a camera without depth has none of them. A camera's
first zone event (``vm/<cam>/zones``) advertises ``/<cam>/zone_events`` (std_msgs/String, the event
as JSON). Frame ids
follow services/ros2/frames.py, as recordings do. See docs/ros2.md.
"""

from __future__ import annotations

import contextlib
import json
import queue
import threading
import time
from dataclasses import dataclass
from typing import Annotated, Literal

import cv2
import msgspec
import numpy as np
import zenoh
from msgspec import Meta

from services.ros2 import wire
from services.ros2.frames import optical_frame_id
from services.ros2.node import NodeConfig, RosNode, RosPublisher, default_domain
from services.ros2.spatial import Spatial
from shared import messages as m
from shared import rosmsg
from shared.frames import frame_image
from shared.handlers import LatestPerKey
from shared.service import Service, serve
from shared.settings import CommonSettings, UsageError, add_flags, load
from shared.zsession import check_endpoint, open_session

TRACKS_FRESH_S = 1.0
"""Annotations come from Tracks; from Detections only when no Tracks came for this long."""


class Ros2Settings(CommonSettings, kw_only=True, forbid_unknown_fields=True):
    multicast_scouting: Annotated[
        bool,
        Meta(
            description="Zenoh multicast scouting; off, as rmw_zenohd's sessions: give -e"
            " for the robot (tcp/HOST:7447) and the pipeline"
        ),
    ] = False
    robot: Annotated[
        list[str],
        Meta(
            description="the robot's rmw_zenohd, e.g. tcp/ROBOT:7447: ROS traffic gets a Zenoh session"
            " of its own there (empty: ROS on this session, whose -e must then reach the robot)"
        ),
    ] = msgspec.field(default_factory=list)
    robot_mode: Annotated[
        Literal["client", "peer"],
        Meta(
            description="mode of the robot session: client (rmw_zenohd carries the"
            " data; rmw_zenoh's nodes listen on localhost only) or peer (same host: straight to"
            " the nodes)"
        ),
    ] = "client"
    cameras: Annotated[
        list[str], Meta(description="cameras to bridge (default: every camera whose results appear)")
    ] = msgspec.field(default_factory=list)
    domain: Annotated[int | None, Meta(description="ROS domain id 0-232 (default: $ROS_DOMAIN_ID, else 0)")] = None
    distro: Annotated[
        wire.Distro,
        Meta(description="the robot's ROS 2 distro: sets the type-hash field (humble: TypeHashNotSupported)"),
    ] = "jazzy"
    attachment: Annotated[
        wire.AttachmentForm,
        Meta(description="sample attachment: positional (rmw_zenoh today) or keyed (Humble <= 0.1.1, Jazzy <= 0.2.3)"),
    ] = "positional"
    scheme: Annotated[
        wire.Scheme,
        Meta(description="rmw_zenoh, or ros2dds for zenoh-bridge-ros2dds (bare topic keys, no attachment)"),
    ] = "rmw_zenoh"
    namespace: Annotated[str, Meta(description="ROS namespace of the node and its relative topics")] = "/"
    node_name: Annotated[str, Meta(description="ROS node name")] = "visionmesh"
    remap: Annotated[list[str], Meta(description="topic remapping /FROM:=/TO, repeatable")] = msgspec.field(
        default_factory=list
    )
    optical_frame: Annotated[
        str, Meta(description="header frame_id; '{cam}' is the camera id (default: <cam>_optical_frame)")
    ] = ""
    images: Annotated[bool, Meta(description="offer /<cam>/image_raw and /<cam>/image_raw/compressed")] = True
    annotations: Annotated[bool, Meta(description="offer /<cam>/annotations")] = True
    spatial: Annotated[
        bool,
        Meta(
            description=(
                "offer /<cam>/detections_3d, /<cam>/tracks_3d, /<cam>/camera_info and /tf_static (cameras with depth)"
            )
        ),
    ] = True
    image_reliable: Annotated[
        bool, Meta(description="image topics reliable (default: best effort, as sensor data)")
    ] = False
    image_depth: Annotated[int, Meta(description="image topics' keep-last depth", ge=1, le=1000)] = 5
    results_reliable: Annotated[bool, Meta(description="detections, tracks and annotations reliable")] = True
    results_depth: Annotated[
        int, Meta(description="detections, tracks and annotations keep-last depth", ge=1, le=1000)
    ] = 10
    zone_events: Annotated[
        bool,
        Meta(description="offer /<cam>/zone_events (std_msgs/String, each zone event as JSON) once one arrives"),
    ] = True


@dataclass
class CameraTopics:
    frame_id: str
    detections: RosPublisher
    tracks: RosPublisher
    annotations: RosPublisher | None
    image: RosPublisher | None
    compressed: RosPublisher | None
    detections_3d: RosPublisher | None = None
    tracks_3d: RosPublisher | None = None
    camera_info: RosPublisher | None = None
    tracks_seen: float = -1e9
    frames_sub: zenoh.Subscriber | None = None
    zone_events: RosPublisher | None = None


def zone_event_json(event: m.ZoneEvent) -> dict:
    """What ``/<cam>/zone_events`` carries: the ZoneEvent's fields as on ``vm/<cam>/zones``."""
    return m.to_builtins(event)


class Bridge:
    def __init__(self, session: zenoh.Session, s: Ros2Settings):
        self.s = s
        self.svc = Service(session, "bridge", msgspec.structs.replace(s, instance=s.instance or "ros2"))
        self.remap = wire.parse_remaps(s.remap)
        domain = default_domain() if s.domain is None else s.domain
        self._stack = contextlib.ExitStack()
        ros_session = (
            session
            if not s.robot
            else self._stack.enter_context(
                open_session(
                    CommonSettings(connect=s.robot, zenoh_mode=s.robot_mode, multicast_scouting=False, shm=s.shm)
                )
            )
        )
        self.node = RosNode(
            ros_session, NodeConfig(domain, s.distro, s.scheme, s.attachment, "/" + s.namespace.strip("/"), s.node_name)
        )
        self.results_qos = wire.qos(s.results_reliable, s.results_depth)
        self.image_qos = wire.qos(s.image_reliable, s.image_depth)
        self.spatial = Spatial(self.node, self.svc, s.distro) if s.spatial else None
        self.cams: dict[str, CameraTopics] = {}
        self.cams_lock = threading.Lock()
        self.work: queue.Queue = queue.Queue(maxsize=256)
        self.frames = LatestPerKey()
        self.watch = threading.Event()
        self.svc.info.update(
            domain=str(domain),
            distro=s.distro,
            scheme=s.scheme,
            node=self.node.token.namespace.rstrip("/") + "/" + s.node_name,
        )
        keys = self.svc.keys
        self._subs = [
            session.declare_subscriber(keys.detections("*"), self._on_result),
            session.declare_subscriber(keys.tracks("*"), self._on_result),
        ]
        if self.spatial is not None:
            self._subs.append(session.declare_subscriber(keys.camera_info("*"), self._on_result))
        if s.zone_events:
            self._subs.append(session.declare_subscriber(keys.zones("*"), self._on_result))
        for cam in s.cameras:
            self._camera(cam)
        if s.scheme == "rmw_zenoh":
            self.node.watch_type_hashes(self._on_conflict)
        self._threads: list[threading.Thread] = []  # started in run(), through Service.worker
        self._last_watch = 0.0

    # -- callbacks: hand over and return -------------------------------------------------------
    def _on_result(self, sample: zenoh.Sample) -> None:
        try:
            self.work.put_nowait(sample)
        except queue.Full:
            self.svc.counters["results_dropped"] += 1

    def _on_conflict(self, ours: wire.Token, remote: wire.Token) -> None:
        self.svc.counters["type_hash_conflicts"] += 1
        if remote.type_hash == wire.HASH_NOT_SUPPORTED:
            hint = "the robot runs Humble: use --distro humble"
        elif ours.type_hash == wire.HASH_NOT_SUPPORTED:
            hint = "the robot runs Iron or later: use --distro jazzy (or kilted, rolling)"
        else:
            hint = "a different message definition (another vision_msgs version?)"
        self.svc.warn.warning(
            f"hash:{ours.topic}:{remote.type_hash}",
            (
                f"{ours.topic}: node {remote.namespace.rstrip('/')}/{remote.node} uses {remote.dds_type}"
                f" {remote.type_hash}, we use {ours.dds_type} {ours.type_hash}; they will never exchange"
                f" data ({hint})"
            ),
        )

    # -- per-camera topics -----------------------------------------------------------------------
    def _camera(self, cam: str) -> CameraTopics | None:
        with self.cams_lock:
            if cam in self.cams or (self.s.cameras and cam not in self.s.cameras):
                return self.cams.get(cam)
            base = wire.ros_name(cam)
            frame_id = optical_frame_id(cam, self.s.optical_frame)

            def pub(suffix: str, typename: str, qos: wire.QoS) -> RosPublisher:
                return self.node.publisher(self.node.topic(f"{base}/{suffix}", self.remap), typename, qos)

            rq, iq = self.results_qos, self.image_qos
            topics = CameraTopics(
                frame_id,
                pub("detections", rosmsg.DETECTION2D_ARRAY, rq),
                pub("tracks", rosmsg.DETECTION2D_ARRAY, rq),
                pub("annotations", rosmsg.IMAGE_ANNOTATIONS, rq) if self.s.annotations else None,
                pub("image_raw", rosmsg.IMAGE, iq) if self.s.images else None,
                pub("image_raw/compressed", rosmsg.COMPRESSED_IMAGE, iq) if self.s.images else None,
            )
            for image_pub in (topics.image, topics.compressed):
                if image_pub is not None:
                    image_pub.on_matching(lambda _matching: self.watch.set())
            self.cams[cam] = topics
            self.svc.gauges["cameras"] = len(self.cams)
            self.svc.log.info(
                "bridging %s as %s/%s/* (%s, %s)",
                cam,
                self.node.config.namespace.rstrip("/"),
                base,
                self.s.scheme,
                self.s.distro,
            )
            self.watch.set()
            return topics

    def _spatial_topics(self, cam: str, topics: CameraTopics) -> None:
        """Depth appeared for ``cam`` (its first CameraInfo): advertise its camera_info and 3D topics."""
        if topics.camera_info is not None:
            return
        base = wire.ros_name(cam)
        rq = self.results_qos

        def pub(suffix: str, typename: str) -> RosPublisher:
            return self.node.publisher(self.node.topic(f"{base}/{suffix}", self.remap), typename, rq)

        with self.cams_lock:
            topics.detections_3d = pub("detections_3d", rosmsg.DETECTION3D_ARRAY)
            topics.tracks_3d = pub("tracks_3d", rosmsg.DETECTION3D_ARRAY)
            topics.camera_info = pub("camera_info", rosmsg.CAMERA_INFO)
        self.svc.log.info("%s has depth: advertising camera_info, detections_3d and tracks_3d", cam)

    def _send(self, pub: RosPublisher | None, msg, counter: str) -> None:
        """Serialise and send ``msg`` if a subscriber matches; nothing at all otherwise."""
        if pub is None or not pub.matched():
            return
        pub.put(rosmsg.serialize(msg, distro=self.s.distro))
        self.svc.counters[counter] += 1

    # -- workers -----------------------------------------------------------------------------------
    def _results_step(self) -> None:
        """One result (Detections, Tracks, CameraInfo, ZoneEvent) out to its ROS 2 topic."""
        handlers = {
            "camera_info": self._on_camera_info,
            "tracks": self._on_tracks,
            "detections": self._on_detections,
            "zones": self._on_zone_event,
        }
        try:
            sample = self.work.get(timeout=0.2)
        except queue.Empty:
            return
        try:
            cam, stream = self.svc.keys.parse(sample.key_expr)
        except ValueError:
            return
        topics = self._camera(cam)
        handler = handlers.get(stream)
        if topics is not None and handler is not None:
            handler(sample, cam, topics)

    def _on_camera_info(self, sample: zenoh.Sample, cam: str, topics: CameraTopics) -> None:
        info = self.svc.decode(sample, m.CameraInfo)
        if info is not None and self.spatial is not None:
            self._spatial_topics(cam, topics)
            self.spatial.on_info(info, topics.camera_info, topics.frame_id)

    def _on_tracks(self, sample: zenoh.Sample, _cam: str, topics: CameraTopics) -> None:
        distro = self.s.distro
        tracks = self.svc.decode(sample, m.Tracks)
        if tracks is None:
            return
        topics.tracks_seen = time.monotonic()
        self._send(topics.tracks, rosmsg.tracks_msg(tracks, topics.frame_id, distro=distro), "tracks_sent")
        if self.spatial is not None:
            self.spatial.send_3d(tracks, topics.tracks_3d, topics.frame_id)
        if topics.annotations is not None and topics.annotations.matched():
            self._send(topics.annotations, rosmsg.annotations_msg(tracks, distro=distro), "annotations_sent")

    def _on_detections(self, sample: zenoh.Sample, _cam: str, topics: CameraTopics) -> None:
        distro = self.s.distro
        dets = self.svc.decode(sample, m.Detections)
        if dets is None:
            return
        self._send(topics.detections, rosmsg.detections_msg(dets, topics.frame_id, distro=distro), "detections_sent")
        if self.spatial is not None:
            self.spatial.send_3d(dets, topics.detections_3d, topics.frame_id)
        stale = time.monotonic() - topics.tracks_seen > TRACKS_FRESH_S
        if stale and topics.annotations is not None and topics.annotations.matched():
            self._send(topics.annotations, rosmsg.annotations_msg(dets, distro=distro), "annotations_sent")

    def _on_zone_event(self, sample: zenoh.Sample, cam: str, topics: CameraTopics) -> None:
        """A zone event as JSON on ``/<cam>/zone_events`` (std_msgs/String), advertised on the
        camera's first one: no standard ROS message carries a zone, a kind and a direction, and a
        String needs no package of ours on the robot (docs/ros2.md)."""
        event = self.svc.decode(sample, m.ZoneEvent)
        if event is None:
            return
        if topics.zone_events is None:
            topic = self.node.topic(f"{wire.ros_name(cam)}/zone_events", self.remap)
            with self.cams_lock:
                topics.zone_events = self.node.publisher(topic, rosmsg.STRING, self.results_qos)
            self.svc.log.info("%s: zone events: advertising %s", cam, topic)
        text = json.dumps(zone_event_json(event), separators=(",", ":"))
        self._send(topics.zone_events, rosmsg.string_msg(text, distro=self.s.distro), "zone_events_sent")

    def _watch_frames(self) -> None:
        """Subscribe to a camera's frames only while one of its image topics has a subscriber."""
        self.watch.clear()
        with self.cams_lock:
            cams = list(self.cams.items())
        for cam, t in cams:
            wanted = any(p is not None and p.matched() for p in (t.image, t.compressed))
            if wanted and t.frames_sub is None:
                t.frames_sub = self.svc.session.declare_subscriber(self.svc.keys.frame(cam), self.frames)
                self.svc.log.info("%s: a ROS subscriber wants images: subscribed to its frames", cam)
            elif not wanted and t.frames_sub is not None:
                t.frames_sub.undeclare()
                t.frames_sub = None
                self.svc.log.info("%s: no ROS subscriber for images: frames unsubscribed", cam)

    def _images_step(self) -> None:
        """The newest frame of a watched camera out as a ROS 2 image (newest wins)."""
        if self.watch.is_set() or time.monotonic() - self._last_watch > 1.0:
            self._last_watch = time.monotonic()
            self._watch_frames()
        sample = self.frames.take(timeout=0.2)
        self.svc.counters["frames_skipped"] = self.frames.replaced  # newest wins: older ones skipped
        if sample is None:
            return
        frame = self.svc.decode(sample, m.Frame)
        topics = self.cams.get(frame.camera_id) if frame is not None else None
        if frame is not None and topics is not None:
            self._send_image(frame, topics)

    def _send_image(self, frame: m.Frame, t: CameraTopics) -> None:
        """The frame as it came on the topic of its kind; converted only for a topic that has a
        subscriber and wants the other kind (raw frames JPEG-encoded, JPEG frames decoded)."""
        distro = self.s.distro
        raw = t.image is not None and t.image.matched()
        compressed = t.compressed is not None and t.compressed.matched()
        if frame.encoding == "jpeg":
            if compressed:
                self._send(t.compressed, rosmsg.image_msg(frame, t.frame_id, distro=distro), "images_sent")
            if raw:
                img = frame_image(frame)
                frame = msgspec.structs.replace(frame, encoding="bgr8", data=np.ascontiguousarray(img).data.cast("B"))
                self._send(t.image, rosmsg.image_msg(frame, t.frame_id, distro=distro), "images_converted")
            return
        if raw:
            self._send(t.image, rosmsg.image_msg(frame, t.frame_id, distro=distro), "images_sent")
        if compressed:
            ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(frame_image(frame)))
            if ok:
                jpeg = msgspec.structs.replace(frame, encoding="jpeg", data=memoryview(buf.tobytes()))
                self._send(t.compressed, rosmsg.image_msg(jpeg, t.frame_id, distro=distro), "images_converted")

    # -- lifecycle ---------------------------------------------------------------------------------
    def run(self) -> int:
        self._threads = [self.svc.worker("results", self._results_step), self.svc.worker("images", self._images_step)]
        self.svc.ready()
        self.svc.stop_event.wait()
        return 0

    def close(self) -> None:
        self.svc.stop_event.set()
        self.frames.wake()
        for thread in self._threads:
            if thread.is_alive():
                thread.join(timeout=2)
        for sub in self._subs:
            sub.undeclare()
        for t in self.cams.values():
            if t.frames_sub is not None:
                t.frames_sub.undeclare()
        self.node.close()
        self._stack.close()
        self.svc.close()


def add_arguments(parser) -> None:
    add_flags(parser, Ros2Settings)


def validate(s: Ros2Settings) -> None:
    domain = default_domain() if s.domain is None else s.domain
    if not 0 <= domain <= 232:
        raise UsageError(f"invalid setting domain: {domain} (a ROS domain id is 0-232)")
    for endpoint in s.robot:
        check_endpoint(endpoint)
    try:
        wire.parse_remaps(s.remap)
        wire.resolve_topic(s.node_name)
        wire.resolve_topic("x", s.namespace)
        for cam in s.cameras:
            wire.resolve_topic(wire.ros_name(cam))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if "/" in s.node_name:
        raise UsageError(f"invalid setting node_name: {s.node_name!r} (no '/'; use --namespace)")


def main(args) -> int:
    s = load(Ros2Settings, "ros2", args)
    validate(s)
    return serve(s, lambda session: Bridge(session, s))
