"""The one conversion path from visionmesh messages to the channels of a recording or a live view.

A ``Mirror`` owns foxglove-sdk channels in one ``foxglove.Context``; whatever sinks that context
has (an MCAP file, the Foxglove WebSocket server, or both) get the same channels:

- **exact**: every message under its Zenoh key, as received (``msgpack``; raw bytes for a
  payload that is no visionmesh message), so that ``visionmesh play`` and the replay source give
  back exactly what was published. The channel metadata names the wire encoding and schema; the
  file's ``visionmesh`` metadata record holds the JSON Schema of every message.
- **ROS 2** (profile ``ros2``: ``cdr``, ``ros2msg`` schema, ``offered_qos_profiles``):
  ``/<cam>/image_raw`` (``sensor_msgs/Image``) or ``/<cam>/image_raw/compressed``
  (``CompressedImage``), ``/<cam>/detections`` and ``/<cam>/tracks``
  (``vision_msgs/Detection2DArray``), ``/<cam>/annotations`` (``foxglove_msgs/ImageAnnotations``
  from the tracks, stamped like the image), ``/<cam>/depth/image_raw`` (``sensor_msgs/Image``,
  ``16UC1`` mm or ``32FC1`` m, aligned to the image) and ``/<cam>/camera_info``
  (``sensor_msgs/CameraInfo``); all with ``frame_id`` the camera id, as the image.
- **JSON** for Foxglove's Plot and Raw Messages panels: ``/stats/<service>/<instance>`` (a
  Status' state, counters and gauges) and ``/<cam>/events`` (TrackEvents without thumbnails).

In a file the exact and JSON channels have no schema record (schema id 0): rosbags' reader and
ROS tools accept a schemaless channel but reject a ``jsonschema`` one in a ROS 2 bag. Over the
Foxglove WebSocket protocol, which requires a schema for JSON, the JSON channels have their
JSON Schema (``json_schemas=True``).
"""

from __future__ import annotations

import json
from typing import Literal

import cv2
import foxglove
import msgspec
import numpy as np
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2.metadata import dump_qos_v8

from shared import messages as m
from shared import rosmsg
from shared.frames import frame_image

Images = Literal["raw", "jpeg", "none"]
EXACT_ENCODING = "msgpack"
META_ENCODING = "visionmesh.encoding"
"""Channel metadata key: the Zenoh encoding the exact channel's payloads were published with."""
META_SCHEMA = "visionmesh.schema"
_FOREVER = QosTime(2147483647, 4294967295)


def _qos(reliable: bool, depth: int) -> str:
    return dump_qos_v8(
        [
            Qos(
                QosHistory.KEEP_LAST,
                depth,
                QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
                QosDurability.VOLATILE,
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
ROS_RESULTS = {
    m.CameraInfo: ("camera_info", rosmsg.camera_info_msg),
    m.Detections: ("detections", rosmsg.detections_msg),
    m.Tracks: ("tracks", rosmsg.tracks_msg),
}
"""The reliable ROS 2 channels: the topic under ``/<cam>/`` and the conversion of each message."""


def _event_schema() -> dict:
    schema = msgspec.json.schema(m.TrackEvent)
    event = dict(schema["$defs"]["TrackEvent"])
    event["properties"] = {k: v for k, v in event["properties"].items() if k != "thumbnail_jpeg"}
    return {**event, "$defs": schema["$defs"]}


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
}
"""What the JSON channels hold, for the WebSocket protocol (a file keeps them schemaless)."""


def file_metadata(prefix: str) -> dict[str, str]:
    """The ``visionmesh`` metadata record of a recording: what the exact channels hold."""
    return {
        "prefix": prefix,
        "exact_encoding": EXACT_ENCODING,
        "json_schema": json.dumps(m.json_schema(), separators=(",", ":")),
    }


class Mirror:
    """Turns each received message into channel messages. Not thread-safe: one worker calls it."""

    def __init__(
        self,
        context: foxglove.Context,
        images: Images = "jpeg",
        jpeg_quality: int = 90,
        distro: str = "jazzy",
        json_schemas: bool = False,
        exact: bool = True,
    ):
        self.ctx = context
        self.exact = exact
        """Keep the exact channels (a recording); Foxglove live cannot decode them."""
        self.json_schemas = json_schemas
        self.images = images
        self.jpeg_quality = jpeg_quality
        self.distro = distro
        self.channels: dict[str, foxglove.Channel] = {}
        self.logged = 0
        self.undecodable = 0

    # -- channels ----------------------------------------------------------------------------
    def _channel(self, topic: str, encoding: str, schema: foxglove.Schema | None, metadata: dict):
        channel = self.channels.get(topic)
        if channel is None:
            channel = self.ctx._create_channel(topic, message_encoding=encoding, schema=schema, metadata=metadata)
            self.channels[topic] = channel
        return channel

    def _ros_channel(self, topic: str, typename: str, qos: str):
        if topic not in self.channels:
            schema = foxglove.Schema(
                name=typename, encoding="ros2msg", data=rosmsg.msgdef(typename, distro=self.distro).encode()
            )
            self._channel(topic, "cdr", schema, {"offered_qos_profiles": qos})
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
        if self.json_schemas and topic not in self.channels:
            schema = foxglove.Schema(
                name=JSON_SCHEMAS[kind].get("title", kind),
                encoding="jsonschema",
                data=json.dumps(JSON_SCHEMAS[kind]).encode(),
            )
        self._log(self._channel(topic, "json", schema, {}), json.dumps(obj).encode(), log_ns)

    # -- messages ----------------------------------------------------------------------------
    def handle(self, key: str, encoding: str, payload: bytes, recv_ns: int) -> None:
        """Log one received message on its exact channel and its ROS 2 / JSON channels."""
        msg_type = m.type_for_encoding(encoding)
        if msg_type is None:  # not ours: kept as it came
            self._log_exact(key, encoding or "application/octet-stream", {META_ENCODING: encoding}, payload, recv_ns)
            return
        try:
            msg = m.decode(payload, msg_type, encoding)
        except m.DecodeError:  # e.g. a header-only message sent with the Frame encoding: kept as is
            self.undecodable += 1
            self._log_exact(key, EXACT_ENCODING, {META_ENCODING: encoding}, payload, recv_ns)
            return
        if msg_type in (m.Frame, m.DepthFrame) and self.images == "none":
            return
        if msg_type is m.Frame:
            msg, payload = self._image(msg, payload)
        self._log_exact(
            key, EXACT_ENCODING, {META_ENCODING: encoding, META_SCHEMA: msg_type.schema_name()}, payload, recv_ns
        )
        if msg_type is m.Frame:
            topic = f"/{msg.camera_id}/image_raw" + ("/compressed" if msg.encoding == "jpeg" else "")
            self._log_ros(topic, rosmsg.image_msg(msg, msg.camera_id, distro=self.distro), QOS_IMAGES, recv_ns)
        elif msg_type is m.DepthFrame:
            self._log_ros(f"/{msg.camera_id}/depth/image_raw", self._depth_image(msg), QOS_IMAGES, recv_ns)
        elif msg_type in ROS_RESULTS:
            topic, to_ros = ROS_RESULTS[msg_type]
            ros = to_ros(msg, msg.camera_id, distro=self.distro)
            self._log_ros(f"/{msg.camera_id}/{topic}", ros, QOS_RESULTS, recv_ns)
            if msg_type is m.Tracks:
                annotations = rosmsg.annotations_msg(msg, distro=self.distro)
                self._log_ros(f"/{msg.camera_id}/annotations", annotations, QOS_RESULTS, recv_ns)
        elif msg_type is m.Status:
            self._log_json(
                f"/stats/{msg.service}/{msg.instance}",
                "stats",
                {"state": msg.state, "counters": msg.counters, "gauges": msg.gauges},
                recv_ns,
            )
        elif msg_type is m.TrackEvent:
            event = m.to_builtins(msg)
            event.pop("thumbnail_jpeg", None)
            self._log_json(f"/{msg.camera_id}/events", "events", event, recv_ns)

    def _depth_image(self, depth: m.DepthFrame):
        """A DepthFrame as sensor_msgs/Image: its pixels as they are (little-endian, packed)."""
        bytes_per_pixel = 2 if depth.encoding == "16UC1" else 4
        return rosmsg.typestore(self.distro).types[rosmsg.IMAGE](
            header=rosmsg.header(depth.stamp_ns, depth.camera_id, distro=self.distro),
            height=depth.height,
            width=depth.width,
            encoding=depth.encoding,
            is_bigendian=0,
            step=depth.width * bytes_per_pixel,
            data=np.frombuffer(depth.data, np.uint8),
        )

    def _image(self, frame: m.Frame, payload: bytes) -> tuple[m.Frame, bytes]:
        """``--images jpeg``: a raw frame becomes a JPEG frame once, for both of its channels."""
        if self.images != "jpeg" or frame.encoding == "jpeg":
            return frame, payload
        ok, buf = cv2.imencode(".jpg", frame_image(frame), [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise m.DecodeError("cannot encode the frame as JPEG")
        frame = msgspec.structs.replace(frame, encoding="jpeg", data=memoryview(buf.tobytes()))
        return frame, m.encode(frame)
