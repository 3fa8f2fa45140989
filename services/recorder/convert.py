"""The one conversion path from visionmesh messages to the channels of a recording or a live view.

A ``Mirror`` owns foxglove-sdk channels in one ``foxglove.Context``; whatever sinks that context
has (an MCAP file, the Foxglove WebSocket server, or both) get the same channels. By default every
channel is ROS 2 (``cdr`` with its ``ros2msg`` schema and ``offered_qos_profiles``), so that a
recording is a valid ROS 2 bag (``tests/recording/test_rosbag2_rules.py``):

- ``/<cam>/image_raw`` (``sensor_msgs/Image``) or ``/<cam>/image_raw/compressed``
  (``CompressedImage``): see ``Images`` for what is stored;
- ``/<cam>/detections`` and ``/<cam>/tracks`` (``vision_msgs/Detection2DArray``),
  ``/<cam>/annotations`` (``foxglove_msgs/ImageAnnotations`` from the tracks, stamped like the
  image);
- with depth: ``/<cam>/depth/image_raw`` (``sensor_msgs/Image``, ``16UC1`` mm or ``32FC1`` m),
  ``/<cam>/camera_info`` (``sensor_msgs/CameraInfo``), ``/tf_static`` (``tf2_msgs/TFMessage``,
  transient local, each camera's base -> optical transform) and, once the camera's CameraInfo has
  come, ``/<cam>/detections_3d`` and ``/<cam>/tracks_3d`` (``vision_msgs/Detection3DArray``);
- ``/stats/<service>/<instance>`` (``diagnostic_msgs/DiagnosticArray``: state, counters, gauges,
  info) and ``/<cam>/events`` (``std_msgs/String``, a TrackEvent as JSON without its thumbnail).

``frame_id``s follow ``services/ros2/frames.py``, as the ROS 2 bridge's.

``exact=True`` (``visionmesh record --exact``) adds every received message under its Zenoh key as
it came (``msgpack``, schemaless; raw bytes for a payload that is no visionmesh message), so that
``visionmesh play`` and the replay source give back exactly what was published. Such a file is no
ROS 2 bag any more (rosbag2 refuses a channel without a schema), so the recorder then writes it
with no profile. ``json_channels=True`` (``visionmesh foxglove``) makes stats and events JSON with
a JSON Schema instead, which Foxglove's Plot panel reads field by field.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from collections.abc import Callable
from typing import Literal

import cv2
import foxglove
import msgspec
import numpy as np
from foxglove._foxglove_py import BaseChannel  # what Context._create_channel returns
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2.metadata import dump_qos_v8

from services.ros2.frames import box_frame, optical_frame_id, transform_to
from services.sources.exact import EXACT_ENCODING, META_SCHEMA
from shared import messages as m
from shared import rosmsg
from shared.frames import frame_image
from shared.geometry import StaticTransform

Images = Literal["auto", "raw", "jpeg", "none"]
"""What a recording keeps of the frames. ``auto``: a lossless frame (one with an assignee) as it
came, a live frame JPEG-encoded once; ``raw``: every frame as it came (its own pixels or JPEG);
``jpeg``: every frame as JPEG (raw ones encoded once); ``none``: no frames and no depth."""
META_ENCODING = "visionmesh.encoding"
"""Channel metadata key: the Zenoh encoding the exact channel's payloads were published with."""
MAX_CAMERAS = 1024
"""Cameras whose CameraInfo is kept (frame ids, 3D); the oldest is forgotten beyond (counted)."""
_FOREVER = QosTime(2147483647, 4294967295)


def _qos(reliable: bool, depth: int, transient_local: bool = False) -> str:
    return dump_qos_v8(
        [
            Qos(
                QosHistory.KEEP_LAST,
                depth,
                QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
                QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
                _FOREVER,
                _FOREVER,
                QosLiveliness.AUTOMATIC,
                _FOREVER,
                False,
            )
        ]
    )


QOS_IMAGES = _qos(False, 5)
QOS_RESULTS = _qos(True, 10)
QOS_TF_STATIC = _qos(True, 1, transient_local=True)
"""tf2's static broadcaster: reliable, transient local, keep last 1."""


def _event_schema() -> dict:
    schema = msgspec.json.schema(m.TrackEvent)
    event = dict(schema["$defs"]["TrackEvent"])
    event["properties"] = {k: v for k, v in event["properties"].items() if k != "thumbnail_jpeg"}
    return {**event, "$defs": schema["$defs"]}


def _zone_event_schema() -> dict:
    schema = msgspec.json.schema(m.ZoneEvent)
    return {**schema["$defs"]["ZoneEvent"], "title": "visionmesh.ZoneEvent", "$defs": schema["$defs"]}


JSON_SCHEMAS = {
    "stats": {
        "title": "visionmesh.Stats",
        "type": "object",
        "properties": {
            "state": {"type": "string"},
            "counters": {"type": "object", "additionalProperties": {"type": "integer"}},
            "gauges": {"type": "object", "additionalProperties": {"type": "number"}},
        },
    },
    "events": _event_schema(),
    "zone_events": _zone_event_schema(),
}
"""What the JSON channels hold (live only: ``json_channels=True``)."""


def file_metadata(prefix: str, exact: bool) -> dict[str, str]:
    """The ``visionmesh`` metadata record of a recording: what the exact channels hold, if any."""
    out = {"prefix": prefix, "exact": "yes" if exact else "no"}
    if exact:
        out.update(exact_encoding=EXACT_ENCODING, json_schema=json.dumps(m.json_schema(), separators=(",", ":")))
    return out


def event_json(event: m.TrackEvent) -> dict:
    out = m.to_builtins(event)
    out.pop("thumbnail_jpeg", None)
    return out


def keeps_raw(images: Images, frame: m.Frame) -> bool:
    """Whether the recording keeps ``frame`` as it came (else it is stored JPEG-encoded)."""
    return frame.encoding == "jpeg" or images == "raw" or (images == "auto" and bool(frame.assignee))


class Mirror:
    """Turns each received message into channel messages. Not thread-safe: one worker calls it."""

    def __init__(
        self,
        context: foxglove.Context,
        images: Images = "auto",
        jpeg_quality: int = 90,
        distro: str = "jazzy",
        json_channels: bool = False,
        exact: bool = False,
    ):
        self.ctx = context
        self.exact = exact
        self.json_channels = json_channels
        self.images = images
        self.jpeg_quality = jpeg_quality
        self.distro = distro
        self.channels: dict[str, BaseChannel] = {}
        self.infos: OrderedDict[str, m.CameraInfo] = OrderedDict()
        """Each camera's latest CameraInfo: its 3D channels and their frames."""
        self.transforms: dict[str, StaticTransform] = {}
        """By child (optical) frame: what ``/tf_static`` holds."""
        self.logged = 0
        self.undecodable = 0
        self.foreign = 0
        """Messages that are no visionmesh message: kept only on exact channels."""
        self.evicted = 0
        self.frame_runs: OrderedDict[tuple[str, str], list[int]] = OrderedDict()
        """(camera, camera run) -> [first seq, last seq, frames seen]: what never came is ``missed``."""
        self._handlers: dict[type, Callable] = {
            m.Frame: self._on_frame,
            m.DepthFrame: self._on_depth,
            m.CameraInfo: self._on_camera_info,
            m.Detections: self._on_results,
            m.Tracks: self._on_results,
            m.Status: self._on_status,
            m.TrackEvent: self._on_event,
            m.ZoneEvent: self._on_zone_event,
        }

    # -- channels ----------------------------------------------------------------------------
    def _channel(self, topic: str, encoding: str, schema: foxglove.Schema | None, metadata: dict) -> BaseChannel:
        if topic not in self.channels:
            self.channels[topic] = self.ctx._create_channel(
                topic, message_encoding=encoding, schema=schema, metadata=metadata
            )
        return self.channels[topic]

    def _ros_channel(self, topic: str, typename: str, qos: str):
        if topic not in self.channels:
            schema = foxglove.Schema(
                name=typename, encoding="ros2msg", data=rosmsg.msgdef(typename, distro=self.distro).encode()
            )
            metadata = {"offered_qos_profiles": qos, "topic_type_hash": rosmsg.type_hash(typename, distro=self.distro)}
            self._channel(topic, "cdr", schema, metadata)
        return self.channels[topic]

    def _log(self, channel, data, log_ns: int) -> None:
        channel.log(bytes(data), log_ns, None)
        self.logged += 1

    def _log_exact(self, key: str, encoding: str, metadata: dict, payload: bytes, log_ns: int) -> None:
        if self.exact:
            self._log(self._channel(key, encoding, None, metadata), payload, log_ns)

    def _log_ros(self, topic: str, msg, qos: str, log_ns: int) -> None:
        typename = rosmsg.type_name(msg)
        self._log(self._ros_channel(topic, typename, qos), rosmsg.serialize(msg, typename, distro=self.distro), log_ns)

    def _log_json(self, topic: str, kind: str, obj: dict, log_ns: int) -> None:
        schema = None
        if topic not in self.channels:
            schema = foxglove.Schema(
                name=JSON_SCHEMAS[kind].get("title", kind),
                encoding="jsonschema",
                data=json.dumps(JSON_SCHEMAS[kind]).encode(),
            )
        self._log(self._channel(topic, "json", schema, {}), json.dumps(obj).encode(), log_ns)

    def count_into(self, counters: dict[str, int]) -> None:
        """The Mirror's own counts into a Status' counters (team names: rejected.zenoh.*, evicted.*)."""
        for name, value in (
            ("rejected.zenoh.undecodable", self.undecodable),
            ("unknown_encoding", self.foreign),
            ("evicted.cameras", self.evicted),
        ):
            if value:
                counters[name] = value

    def frame_id(self, camera_id: str) -> str:
        return optical_frame_id(camera_id)

    # -- messages ----------------------------------------------------------------------------
    def handle(self, key: str, encoding: str, payload: bytes, recv_ns: int) -> None:
        """Log one received message on its ROS 2 (or JSON) channels, and its exact channel."""
        msg_type = m.type_for_encoding(encoding)
        if msg_type is None:  # not ours: only an exact recording keeps it, as it came
            self.foreign += 1
            self._log_exact(key, encoding or "application/octet-stream", {META_ENCODING: encoding}, payload, recv_ns)
            return
        try:
            msg = m.decode(payload, msg_type, encoding)
        except m.DecodeError:  # e.g. a header-only message sent with the Frame encoding: kept as is
            self.undecodable += 1
            self._log_exact(key, EXACT_ENCODING, {META_ENCODING: encoding}, payload, recv_ns)
            return
        if isinstance(msg, m.Frame):
            self._count_frame(msg)
        if msg_type in (m.Frame, m.DepthFrame) and self.images == "none":
            return
        if isinstance(msg, m.Frame):
            msg, payload = self._image(msg, payload)
        self._log_exact(
            key, EXACT_ENCODING, {META_ENCODING: encoding, META_SCHEMA: msg_type.schema_name()}, payload, recv_ns
        )
        handler = self._handlers.get(msg_type)
        if handler is not None:
            handler(msg, recv_ns)

    @property
    def missed(self) -> int:
        """Frames of the seen camera runs that never reached us (seq gaps: lost before the queue)."""
        return sum(last - first + 1 - seen for first, last, seen in self.frame_runs.values() if seen)

    def _count_frame(self, frame: m.Frame) -> None:
        run = self.frame_runs.setdefault((frame.camera_id, frame.stream), [frame.seq, frame.seq, 0])
        self.frame_runs.move_to_end((frame.camera_id, frame.stream))
        run[0], run[1], run[2] = min(run[0], frame.seq), max(run[1], frame.seq), run[2] + 1
        if len(self.frame_runs) > MAX_CAMERAS:
            self.frame_runs.popitem(last=False)
            self.evicted += 1

    def _on_frame(self, frame: m.Frame, recv_ns: int) -> None:
        topic = f"/{frame.camera_id}/image_raw" + ("/compressed" if frame.encoding == "jpeg" else "")
        msg = rosmsg.image_msg(frame, self.frame_id(frame.camera_id), distro=self.distro)
        self._log_ros(topic, msg, QOS_IMAGES, recv_ns)

    def _on_depth(self, depth: m.DepthFrame, recv_ns: int) -> None:
        self._log_ros(f"/{depth.camera_id}/depth/image_raw", self._depth_image(depth), QOS_IMAGES, recv_ns)

    def _on_camera_info(self, info: m.CameraInfo, recv_ns: int) -> None:
        self.infos[info.camera_id] = info
        self.infos.move_to_end(info.camera_id)
        if len(self.infos) > MAX_CAMERAS:
            self.infos.popitem(last=False)
            self.evicted += 1
        ros = rosmsg.camera_info_msg(info, self.frame_id(info.camera_id), distro=self.distro)
        self._log_ros(f"/{info.camera_id}/camera_info", ros, QOS_RESULTS, recv_ns)
        transform = transform_to(info, self.frame_id(info.camera_id))
        if transform is not None and self.transforms.get(transform.child_frame) != transform:
            self.transforms[transform.child_frame] = transform
            if len(self.transforms) > MAX_CAMERAS:
                self.transforms.pop(next(iter(self.transforms)))
            tf = rosmsg.tf_message(list(self.transforms.values()), info.stamp_ns, distro=self.distro)
            self._log_ros("/tf_static", tf, QOS_TF_STATIC, recv_ns)

    def _on_results(self, result: m.Detections | m.Tracks, recv_ns: int) -> None:
        cam = result.camera_id
        if isinstance(result, m.Tracks):
            name, ros = "tracks", rosmsg.tracks_msg(result, self.frame_id(cam), distro=self.distro)
        else:
            name, ros = "detections", rosmsg.detections_msg(result, self.frame_id(cam), distro=self.distro)
        self._log_ros(f"/{cam}/{name}", ros, QOS_RESULTS, recv_ns)
        if isinstance(result, m.Tracks):
            self._log_ros(
                f"/{cam}/annotations", rosmsg.annotations_msg(result, distro=self.distro), QOS_RESULTS, recv_ns
            )
        info = self.infos.get(cam)
        if info is not None:  # a camera with depth: its 3D channel, from its first CameraInfo on
            frame, orientation = box_frame(result, info, self.frame_id(cam))
            msg = rosmsg.detections3d_msg(result, frame, orientation, distro=self.distro)
            self._log_ros(f"/{cam}/{name}_3d", msg, QOS_RESULTS, recv_ns)

    def _on_status(self, status: m.Status, recv_ns: int) -> None:
        topic = f"/stats/{status.service}/{status.instance}"
        if self.json_channels:
            stats = {"state": status.state, "counters": status.counters, "gauges": status.gauges}
            self._log_json(topic, "stats", stats, recv_ns)
        else:
            self._log_ros(topic, rosmsg.diagnostics_msg(status, distro=self.distro), QOS_RESULTS, recv_ns)

    def _on_event(self, event: m.TrackEvent, recv_ns: int) -> None:
        topic = f"/{event.camera_id}/events"
        if self.json_channels:
            self._log_json(topic, "events", event_json(event), recv_ns)
        else:
            text = json.dumps(event_json(event), separators=(",", ":"))
            self._log_ros(topic, rosmsg.string_msg(text, distro=self.distro), QOS_RESULTS, recv_ns)

    def _on_zone_event(self, event: m.ZoneEvent, recv_ns: int) -> None:
        """A zone event as the ROS 2 bridge sends it: ``/<cam>/zone_events``, its fields as JSON."""
        topic = f"/{event.camera_id}/zone_events"
        if self.json_channels:
            self._log_json(topic, "zone_events", m.to_builtins(event), recv_ns)
        else:
            text = json.dumps(m.to_builtins(event), separators=(",", ":"))
            self._log_ros(topic, rosmsg.string_msg(text, distro=self.distro), QOS_RESULTS, recv_ns)

    def _depth_image(self, depth: m.DepthFrame):
        """A DepthFrame as sensor_msgs/Image: its pixels as they are (little-endian, packed)."""
        bytes_per_pixel = 2 if depth.encoding == "16UC1" else 4
        return rosmsg.typestore(self.distro).types[rosmsg.IMAGE](
            header=rosmsg.header(depth.stamp_ns, self.frame_id(depth.camera_id), distro=self.distro),
            height=depth.height,
            width=depth.width,
            encoding=depth.encoding,
            is_bigendian=0,
            step=depth.width * bytes_per_pixel,
            data=np.frombuffer(depth.data, np.uint8),
        )

    def _image(self, frame: m.Frame, payload: bytes) -> tuple[m.Frame, bytes]:
        """A frame the recording stores as JPEG (``Images``) is encoded once, for all its channels."""
        if keeps_raw(self.images, frame):
            return frame, payload
        ok, buf = cv2.imencode(".jpg", frame_image(frame), [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise m.DecodeError("cannot encode the frame as JPEG")
        frame = msgspec.structs.replace(frame, encoding="jpeg", data=memoryview(buf.tobytes()))
        return frame, m.encode(frame)
