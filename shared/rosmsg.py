"""ROS 2 messages without ROS: visionmesh messages to and from their ROS 2 equivalents, as CDR.

Pure (no Zenoh, no I/O besides reading the ``.msg`` files kept in ``shared/ros_msgs``). Built on
rosbags' type stores, with vision_msgs 4.x and foxglove_msgs/ImageAnnotations registered from
those files (see shared/ros_msgs/NOTICE for their licences).

Stable interface (the bridge, the ROS camera source and the MCAP recorder use exactly these):

- ``typestore(distro="jazzy")`` the rosbags Typestore for humble | jazzy | kilted | rolling.
- ``image_msg(frame, frame_id="", *, distro)`` a Frame as ``sensor_msgs/msg/Image`` (bgr8, rgb8,
  mono8; the pixels are viewed, not copied) or ``sensor_msgs/msg/CompressedImage`` (jpeg).
- ``detections_msg(dets, frame_id, *, distro)`` Detections as ``vision_msgs/msg/Detection2DArray``.
- ``tracks_msg(tracks, frame_id, *, distro)`` Tracks as a Detection2DArray whose ``id`` is the
  track id.
- ``annotations_msg(result, *, distro)`` Detections or Tracks as
  ``foxglove_msgs/msg/ImageAnnotations``: one LINE_LOOP box and one text label per object.
- ``bgr_from_image(msg)`` BGR pixels of an Image or CompressedImage; ``stamp_ns(msg)`` its
  header stamp in ns since the epoch.
- ``serialize(msg, typename=None, *, distro) -> memoryview`` CDR (little endian, with its 4-byte
  header); ``deserialize(buf, typename, *, distro)``.
- ``msgdef(typename, *, distro)`` the concatenated ``.msg`` text (MCAP ``ros2msg`` schema data).
- ``type_hash(typename, *, distro)`` ``RIHS01_<64 hex>`` (REP 2011).
- ``type_name(msg)`` a message's ``pkg/msg/Name``.
- ``header(stamp_ns, frame_id, *, distro)`` a std_msgs/Header; ``ros_time(ns, *, distro)`` a
  builtin_interfaces/Time.
- ``detections3d_msg(result, frame_id, orientation, *, distro)`` the objects of Detections or
  Tracks that carry ``position_m``, as ``vision_msgs/msg/Detection3DArray``.
- ``tf_message(transforms, stamp_ns, *, distro)`` StaticTransforms as ``tf2_msgs/msg/TFMessage``;
  ``camera_info_msg(info, frame_id, *, distro)`` a CameraInfo as ``sensor_msgs/msg/CameraInfo``.
- ``depth_from_image(msg)`` an aligned depth Image as uint16 mm or float32 m;
  ``intrinsics_of(msg)`` a sensor_msgs/CameraInfo as ``shared.geometry.Intrinsics``;
  ``cdr_stamp_ns(buf)`` the header stamp of a CDR message that starts with a std_msgs/Header.
- ``diagnostics_msg(status, *, distro)`` a Status as ``diagnostic_msgs/msg/DiagnosticArray``;
  ``string_msg(text, *, distro)`` a ``std_msgs/msg/String``.
- Type names: ``IMAGE``, ``COMPRESSED_IMAGE``, ``DETECTION2D_ARRAY``, ``DETECTION3D_ARRAY``,
  ``IMAGE_ANNOTATIONS``, ``TF_MESSAGE``, ``CAMERA_INFO``, ``DIAGNOSTIC_ARRAY``, ``STRING``; ``ImageError`` for an image
  ``bgr_from_image`` or ``depth_from_image`` cannot convert.

Every function takes ``distro`` (default ``"jazzy"``); Humble, Jazzy and Kilted share these
definitions, so the CDR bytes are the same for all of them.
"""

from __future__ import annotations

import functools
import struct
from pathlib import Path

import cv2
import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from shared import messages as m
from shared.geometry import DISTORTION_MODELS, Intrinsics

DISTROS = {
    "humble": Stores.ROS2_HUMBLE,
    "jazzy": Stores.ROS2_JAZZY,
    "kilted": Stores.ROS2_KILTED,
    "rolling": Stores.LATEST,
}
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
DETECTION2D_ARRAY = "vision_msgs/msg/Detection2DArray"
DETECTION3D_ARRAY = "vision_msgs/msg/Detection3DArray"
IMAGE_ANNOTATIONS = "foxglove_msgs/msg/ImageAnnotations"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
STRING = "std_msgs/msg/String"
MSG_DIR = Path(__file__).with_name("ros_msgs")
_BOX_COLORS = [
    (0.90, 0.10, 0.29),
    (0.24, 0.71, 0.29),
    (1.0, 0.88, 0.10),
    (0.0, 0.51, 0.78),
    (0.96, 0.51, 0.19),
    (0.57, 0.12, 0.71),
    (0.27, 0.94, 0.94),
    (0.94, 0.20, 0.90),
]


@functools.cache
def typestore(distro: str = "jazzy"):
    """The rosbags Typestore of ``distro`` with vision_msgs and foxglove_msgs registered."""
    if distro not in DISTROS:
        raise ValueError(f"unknown ROS 2 distro {distro!r}: one of {', '.join(DISTROS)}")
    store = get_typestore(DISTROS[distro])
    types = {}
    for path in sorted(MSG_DIR.glob("*/*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{path.parent.name}/msg/{path.stem}"))
    store.register(types)
    return store


def _t(distro: str, name: str):
    return typestore(distro).types[name]


def type_name(msg) -> str:
    return msg.__msgtype__


def serialize(msg, typename: str | None = None, *, distro: str = "jazzy") -> memoryview:
    """CDR little endian with its encapsulation header; the only copy of an image's pixels."""
    return typestore(distro).serialize_cdr(msg, typename or type_name(msg))


def deserialize(buf, typename: str, *, distro: str = "jazzy"):
    """The message in ``buf``; array fields are views into ``buf`` (no copy)."""
    return typestore(distro).deserialize_cdr(buf, typename)


def msgdef(typename: str, *, distro: str = "jazzy") -> str:
    """The ``.msg`` text of ``typename`` followed by its dependencies (MCAP ``ros2msg`` schema)."""
    return typestore(distro).generate_msgdef(typename, ros_version=2)[0]


def type_hash(typename: str, *, distro: str = "jazzy") -> str:
    """``RIHS01_<sha256 hex>`` of the type description (REP 2011), as Iron and later compute it."""
    return typestore(distro).hash_rihs01(typename)


# -- visionmesh -> ROS ---------------------------------------------------------------------------
def ros_time(ns: int, *, distro: str = "jazzy"):
    """``builtin_interfaces/msg/Time`` of ``ns`` since the epoch."""
    return _t(distro, "builtin_interfaces/msg/Time")(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(stamp: int, frame_id: str, *, distro: str = "jazzy"):
    return _t(distro, "std_msgs/msg/Header")(stamp=ros_time(stamp, distro=distro), frame_id=frame_id)


def image_msg(frame: m.Frame, frame_id: str = "", *, distro: str = "jazzy"):
    """An Image (raw frames, pixels viewed in place) or a CompressedImage (JPEG frames)."""
    hdr = header(frame.stamp_ns, frame_id, distro=distro)
    data = np.frombuffer(frame.data, np.uint8)
    if frame.encoding == "jpeg":
        return _t(distro, COMPRESSED_IMAGE)(header=hdr, format="jpeg", data=data)
    step = frame.width * m.CHANNELS[frame.encoding]
    return _t(distro, IMAGE)(
        header=hdr,
        height=frame.height,
        width=frame.width,
        encoding=frame.encoding,
        is_bigendian=0,
        step=step,
        data=data,
    )


def _detection2d(hdr, box, label: str, score: float, object_id: str, distro: str):
    t = functools.partial(_t, distro)
    x1, y1, x2, y2 = box
    center = t("vision_msgs/msg/Pose2D")(
        position=t("vision_msgs/msg/Point2D")(x=(x1 + x2) / 2, y=(y1 + y2) / 2), theta=0.0
    )
    bbox = t("vision_msgs/msg/BoundingBox2D")(center=center, size_x=x2 - x1, size_y=y2 - y1)
    pose = t("geometry_msgs/msg/PoseWithCovariance")(
        pose=t("geometry_msgs/msg/Pose")(
            position=t("geometry_msgs/msg/Point")(x=0.0, y=0.0, z=0.0),
            orientation=t("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0),
        ),
        covariance=np.zeros(36, np.float64),
    )
    hypothesis = t("vision_msgs/msg/ObjectHypothesisWithPose")(
        hypothesis=t("vision_msgs/msg/ObjectHypothesis")(class_id=label, score=float(score)), pose=pose
    )
    return t("vision_msgs/msg/Detection2D")(header=hdr, results=[hypothesis], bbox=bbox, id=object_id)


def detections_msg(dets: m.Detections, frame_id: str, *, distro: str = "jazzy"):
    """A Detection2DArray: box centre and full size in pixels, ``class_id`` = the label, ``id`` empty.
    Header stamp = the frame's capture time."""
    hdr = header(dets.stamp_ns, frame_id, distro=distro)
    return _t(distro, DETECTION2D_ARRAY)(
        header=hdr, detections=[_detection2d(hdr, d.box, d.label, d.score, "", distro) for d in dets.detections]
    )


def tracks_msg(tracks: m.Tracks, frame_id: str, *, distro: str = "jazzy"):
    """A Detection2DArray of the confirmed tracks, ``id`` = the track id (decimal)."""
    hdr = header(tracks.stamp_ns, frame_id, distro=distro)
    return _t(distro, DETECTION2D_ARRAY)(
        header=hdr,
        detections=[_detection2d(hdr, t.box, t.label, t.score, str(t.track_id), distro) for t in tracks.tracks],
    )


def _pose(position, orientation, distro: str):
    t = functools.partial(_t, distro)
    x, y, z = (float(v) for v in position)
    qx, qy, qz, qw = (float(v) for v in orientation)
    return t("geometry_msgs/msg/Pose")(
        position=t("geometry_msgs/msg/Point")(x=x, y=y, z=z),
        orientation=t("geometry_msgs/msg/Quaternion")(x=qx, y=qy, z=qz, w=qw),
    )


def detections3d_msg(
    result: m.Detections | m.Tracks, frame_id: str, orientation=(0.0, 0.0, 0.0, 1.0), *, distro: str = "jazzy"
):
    """A Detection3DArray of the objects that carry ``position_m`` (the others are left out).

    ``bbox.center`` is the position with ``orientation`` (that of the camera's optical frame in
    ``frame_id``, so the box faces the camera), ``bbox.size`` is (width, height, 0): the box's
    extent along the image's x and y, none in depth. ``results[0]`` has the label, the score and
    the same pose; ``id`` is the track id for Tracks, empty for Detections."""
    t = functools.partial(_t, distro)
    hdr = header(result.stamp_ns, frame_id, distro=distro)
    objects: list[m.Track] | list[m.Detection] = result.tracks if isinstance(result, m.Tracks) else result.detections
    out = []
    for obj in objects:
        if obj.position_m is None:
            continue
        pose = _pose(obj.position_m, orientation, distro)
        width, height = obj.size_m or (0.0, 0.0)
        hypothesis = t("vision_msgs/msg/ObjectHypothesisWithPose")(
            hypothesis=t("vision_msgs/msg/ObjectHypothesis")(class_id=obj.label, score=float(obj.score)),
            pose=t("geometry_msgs/msg/PoseWithCovariance")(pose=pose, covariance=np.zeros(36, np.float64)),
        )
        bbox = t("vision_msgs/msg/BoundingBox3D")(
            center=pose, size=t("geometry_msgs/msg/Vector3")(x=float(width), y=float(height), z=0.0)
        )
        out.append(
            t("vision_msgs/msg/Detection3D")(
                header=hdr, results=[hypothesis], bbox=bbox, id=str(obj.track_id) if isinstance(obj, m.Track) else ""
            )
        )
    return t(DETECTION3D_ARRAY)(header=hdr, detections=out)


def tf_message(transforms, stamp_ns: int, *, distro: str = "jazzy"):
    """A TFMessage of ``shared.geometry.StaticTransform``s: ``header.frame_id`` the parent (base)
    frame, ``child_frame_id`` the optical frame, as tf2's static broadcaster sends them."""
    t = functools.partial(_t, distro)
    out = []
    for tr in transforms:
        x, y, z = tr.translation
        qx, qy, qz, qw = tr.rotation
        out.append(
            t("geometry_msgs/msg/TransformStamped")(
                header=header(stamp_ns, tr.parent_frame, distro=distro),
                child_frame_id=tr.child_frame,
                transform=t("geometry_msgs/msg/Transform")(
                    translation=t("geometry_msgs/msg/Vector3")(x=x, y=y, z=z),
                    rotation=t("geometry_msgs/msg/Quaternion")(x=qx, y=qy, z=qz, w=qw),
                ),
            )
        )
    return t(TF_MESSAGE)(transforms=out)


def camera_info_msg(info: m.CameraInfo, frame_id: str, *, distro: str = "jazzy"):
    """sensor_msgs/CameraInfo of the intrinsics: K, D, R = I, P = [K | 0]; ``none`` is sent as
    ``plumb_bob`` with zero coefficients (what ROS drivers send for an undistorted image)."""
    t = functools.partial(_t, distro)
    model = "plumb_bob" if info.distortion_model == "none" else info.distortion_model
    d = list(info.d) + [0.0] * (max(DISTORTION_MODELS[model], len(info.d)) - len(info.d))
    k = [info.fx, 0.0, info.cx, 0.0, info.fy, info.cy, 0.0, 0.0, 1.0]
    p = [info.fx, 0.0, info.cx, 0.0, 0.0, info.fy, info.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    roi = t("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return t(CAMERA_INFO)(
        header=header(info.stamp_ns, frame_id, distro=distro),
        height=info.height,
        width=info.width,
        distortion_model=model,
        d=np.array(d, np.float64),
        k=np.array(k, np.float64),
        r=np.eye(3).reshape(-1),
        p=np.array(p, np.float64),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def annotations_msg(result: m.Detections | m.Tracks, *, distro: str = "jazzy"):
    """ImageAnnotations stamped like the image: a closed box outline (LINE_LOOP, colour per class
    or per track) and a label ``"<label> <score> #<track id>"`` above its top-left corner."""
    t = functools.partial(_t, distro)
    stamp = ros_time(result.stamp_ns, distro=distro)
    color, point = t("foxglove_msgs/msg/Color"), t("foxglove_msgs/msg/Point2")
    points_type = t("foxglove_msgs/msg/PointsAnnotation")
    boxes, texts = [], []
    objects = result.tracks if isinstance(result, m.Tracks) else result.detections
    for obj in objects:
        track_id = getattr(obj, "track_id", None)
        x1, y1, x2, y2 = obj.box
        rgb = _BOX_COLORS[(obj.class_id if track_id is None else track_id) % len(_BOX_COLORS)]
        outline = color(r=rgb[0], g=rgb[1], b=rgb[2], a=1.0)
        boxes.append(
            points_type(
                timestamp=stamp,
                type=points_type.LINE_LOOP,
                points=[point(x=x1, y=y1), point(x=x2, y=y1), point(x=x2, y=y2), point(x=x1, y=y2)],
                outline_color=outline,
                outline_colors=[],
                fill_color=color(r=0.0, g=0.0, b=0.0, a=0.0),
                thickness=2.0,
            )
        )
        text = f"{obj.label} {obj.score:.2f}" + ("" if track_id is None else f" #{track_id}")
        texts.append(
            t("foxglove_msgs/msg/TextAnnotation")(
                timestamp=stamp,
                position=point(x=x1, y=max(0.0, y1 - 16.0)),
                text=text,
                font_size=14.0,
                text_color=color(r=1.0, g=1.0, b=1.0, a=1.0),
                background_color=outline,
            )
        )
    return t(IMAGE_ANNOTATIONS)(circles=[], points=boxes, texts=texts)


_LEVELS = {"error": 2, "stopping": 3, "starting": 1}
"""DiagnosticStatus level of a service state (OK=0, WARN=1, ERROR=2, STALE=3); others are OK."""


def diagnostics_msg(status: m.Status, *, distro: str = "jazzy"):
    """A DiagnosticArray of one DiagnosticStatus: ``name`` ``<service>/<instance>``, ``message``
    the state, ``hardware_id`` the host, ``values`` ``counters.<k>``, ``gauges.<k>`` and
    ``info.<k>`` as strings (what Foxglove's Diagnostics panels and ``rqt_runtime_monitor`` show)."""
    t = functools.partial(_t, distro)
    kv = t("diagnostic_msgs/msg/KeyValue")
    values = [kv(key=f"counters.{k}", value=str(v)) for k, v in status.counters.items()]
    values += [kv(key=f"gauges.{k}", value=repr(float(v))) for k, v in status.gauges.items()]
    values += [kv(key=f"info.{k}", value=str(v)) for k, v in status.info.items()]
    entry = t("diagnostic_msgs/msg/DiagnosticStatus")(
        level=_LEVELS.get(status.state, 0),
        name=f"{status.service}/{status.instance}",
        message=status.state,
        hardware_id=status.host,
        values=values,
    )
    return t(DIAGNOSTIC_ARRAY)(header=header(status.stamp_ns, "", distro=distro), status=[entry])


def string_msg(text: str, *, distro: str = "jazzy"):
    return _t(distro, STRING)(data=text)


# -- ROS -> visionmesh ---------------------------------------------------------------------------
_TO_BGR = {
    "rgb8": cv2.COLOR_RGB2BGR,
    "mono8": cv2.COLOR_GRAY2BGR,
    "8UC1": cv2.COLOR_GRAY2BGR,
    "bgra8": cv2.COLOR_BGRA2BGR,
    "rgba8": cv2.COLOR_RGBA2BGR,
    "yuv422": cv2.COLOR_YUV2BGR_UYVY,
    "uyvy": cv2.COLOR_YUV2BGR_UYVY,
    "yuv422_yuy2": cv2.COLOR_YUV2BGR_YUY2,
    "yuyv": cv2.COLOR_YUV2BGR_YUY2,
}
_CHANNELS = {
    "bgr8": 3,
    "8UC3": 3,
    "rgb8": 3,
    "mono8": 1,
    "8UC1": 1,
    "bgra8": 4,
    "rgba8": 4,
    "yuv422": 2,
    "uyvy": 2,
    "yuv422_yuy2": 2,
    "yuyv": 2,
}
RAW_ENCODINGS = (*_CHANNELS, "mono16", "16UC1")


class ImageError(ValueError):
    """An Image or CompressedImage that cannot become BGR pixels (unknown encoding, bad size)."""


def stamp_ns(msg) -> int:
    """The header stamp of ``msg`` in ns since the epoch."""
    stamp = msg.header.stamp
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def bgr_from_image(msg) -> np.ndarray:
    """BGR uint8 pixels (H, W, 3) of an Image or CompressedImage (JPEG or PNG).

    bgr8 data is viewed, not copied. mono16 keeps its high byte; 16UC1 (usually depth in mm) is
    scaled so that the frame's largest value is 255."""
    if type_name(msg).endswith("/CompressedImage"):
        img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise ImageError(f"undecodable CompressedImage (format {msg.format!r})")
        return img
    enc, h, w, step = msg.encoding, msg.height, msg.width, msg.step
    dtype: np.dtype
    if enc in ("mono16", "16UC1"):
        row_bytes, dtype = w * 2, np.dtype(">u2" if msg.is_bigendian else "<u2")
    elif enc in _CHANNELS:
        row_bytes, dtype = w * _CHANNELS[enc], np.dtype("u1")
    else:
        raise ImageError(f"unsupported Image encoding {enc!r}: one of {', '.join(RAW_ENCODINGS)}")
    data = np.asarray(msg.data, np.uint8)
    if h == 0 or w == 0 or step < row_bytes or len(data) < step * (h - 1) + row_bytes:
        raise ImageError(f"Image {w}x{h} {enc} step {step} does not fit {len(data)} bytes")
    rows = np.lib.stride_tricks.as_strided(data, (h, row_bytes), (step, 1))
    if dtype.itemsize == 2:
        pixels = rows.copy().view(dtype).reshape(h, w)
        if enc == "mono16":
            gray = (pixels >> 8).astype(np.uint8)
        else:
            top = int(pixels.max()) or 1
            gray = (pixels.astype(np.float32) * (255.0 / top)).astype(np.uint8)
        return cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    channels = _CHANNELS[enc]
    img = rows.reshape(h, w, channels)  # a view when rows are packed, a copy when padded
    if enc in ("bgr8", "8UC3"):
        return img
    if channels == 2:
        img = np.ascontiguousarray(img)
    return cv2.cvtColor(img, _TO_BGR[enc])


_DEPTH_TYPES = {"16UC1": "u2", "mono16": "u2", "32FC1": "f4"}


def depth_from_image(msg) -> np.ndarray:
    """An aligned depth Image as a packed (H, W) array: ``16UC1``/``mono16`` uint16 millimetres,
    ``32FC1`` float32 metres (native byte order; a copy, so the sample can go)."""
    enc, h, w, step = msg.encoding, msg.height, msg.width, msg.step
    if enc not in _DEPTH_TYPES:
        raise ImageError(f"unsupported depth encoding {enc!r}: one of {', '.join(_DEPTH_TYPES)}")
    dtype = np.dtype((">" if msg.is_bigendian else "<") + _DEPTH_TYPES[enc])
    data = np.asarray(msg.data, np.uint8)
    row_bytes = w * dtype.itemsize
    if h == 0 or w == 0 or step < row_bytes or len(data) < step * (h - 1) + row_bytes:
        raise ImageError(f"depth Image {w}x{h} {enc} step {step} does not fit {len(data)} bytes")
    rows = np.lib.stride_tricks.as_strided(data, (h, row_bytes), (step, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(h, w).astype(dtype.newbyteorder("="))


def intrinsics_of(msg) -> Intrinsics:
    """The intrinsics of a sensor_msgs/CameraInfo: fx, fy, cx, cy = K[0], K[4], K[2], K[5];
    ``plumb_bob`` or ``rational_polynomial`` D (an empty model with no D: none). ValueError for
    another model (``equidistant``) or an uncalibrated camera (K all zeros)."""
    k, d = [float(v) for v in msg.k], tuple(float(v) for v in msg.d)
    model = msg.distortion_model or ("none" if not any(d) else "plumb_bob")
    if model not in DISTORTION_MODELS:
        raise ValueError(f"unsupported distortion model {model!r}: one of {', '.join(DISTORTION_MODELS)}")
    n = DISTORTION_MODELS[model]
    return Intrinsics(int(msg.width), int(msg.height), k[0], k[4], k[2], k[5], model, d[:n] if n else ())


def cdr_stamp_ns(buf) -> int:
    """The header stamp (ns) of a little-endian CDR message whose first field is a std_msgs/Header,
    read without decoding the rest (how a callback sorts depth images by time, cheaply)."""
    sec, nanosec = struct.unpack_from("<iI", buf, 4)
    return sec * 1_000_000_000 + nanosec
