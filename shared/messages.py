"""The wire format: every visionmesh message, as msgspec Structs encoded as MessagePack.

This module is the single source of truth. ``visionmesh schema`` prints its JSON Schema and
``docs/protocol.md`` is generated from it.

Each message travels with a Zenoh encoding ``application/msgpack;visionmesh.<Name>/<version>``.
A consumer checks that string before decoding, so a payload of the wrong type or version is
counted and rejected instead of being half-decoded. Field names are plain map keys so that any
MessagePack library in any language can read them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Annotated, Any, ClassVar, Literal, TypeVar, cast

import msgspec
from msgspec import Meta, Struct

from shared.keys import NAME_MAX, NAME_PATTERN

SCHEMA_PREFIX = "visionmesh."
MAX_PAYLOAD_BYTES = 32 * 1024 * 1024
INT64_MAX = 2**63 - 1

Encoding = Literal["bgr8", "rgb8", "mono8", "jpeg"]
CHANNELS = {"bgr8": 3, "rgb8": 3, "mono8": 1}

NonNegInt = Annotated[int, Meta(ge=0)]


Dimension = Annotated[int, Meta(ge=1, le=16384)]

# Identifiers are checked at decode: a name that becomes a key chunk follows the one rule of
# shared/keys.py; text that only travels (labels, model names, hosts) is printable and short.
_NAME_BODY = NAME_PATTERN[1:].removesuffix("$(?!\\n)")
Name = Annotated[
    str,
    Meta(
        pattern=NAME_PATTERN,
        max_length=NAME_MAX,
        description=(
            "A name that becomes a key chunk: letters, digits, '_', '.', '-', at most 64, starting with"
            " a letter or digit."
        ),
    ),
]
OptionalName = Annotated[str, Meta(pattern=f"^({_NAME_BODY})?$(?!\\n)", max_length=NAME_MAX)]


PRINTABLE_PATTERN = r"^[^\x00-\x1f\x7f]*$(?!\n)"
"""Text without control characters; each alias below adds its own length limit."""
Label = Annotated[str, Meta(pattern=PRINTABLE_PATTERN, max_length=64)]
Printable128 = Annotated[str, Meta(pattern=PRINTABLE_PATTERN, max_length=128)]
Printable255 = Annotated[str, Meta(pattern=PRINTABLE_PATTERN, max_length=255)]
MAX_OBJECTS = 2048
"""Detections or tracks in one message (a detector keeps at most 300 per frame by default)."""
MAX_THUMBNAIL_BYTES = 1024 * 1024
Box = Annotated[list[float], Meta(min_length=4, max_length=4, description="x1, y1, x2, y2 in source-image pixels.")]


class Message(Struct, kw_only=True, omit_defaults=False):
    """Base of every message; ``version`` rises on any incompatible change."""

    version: ClassVar[int] = 1

    @classmethod
    def schema_name(cls) -> str:
        return f"{SCHEMA_PREFIX}{cls.__name__}/{cls.version}"

    @classmethod
    def wire_encoding(cls) -> str:
        return f"application/msgpack;{cls.schema_name()}"


class Frame(Message, kw_only=True):
    """One image. ``seq`` rises by one for every frame a camera publishes."""

    camera_id: Name
    seq: NonNegInt
    stamp_ns: Annotated[
        NonNegInt,
        Meta(
            description="Capture time (ns since the Unix epoch). Live sources: the wall clock when"
            " the frame was captured. Recorded sources (files, folders, recordings): the"
            " run's start plus the frame's media time, so results do not depend on the"
            " machine's speed."
        ),
    ]
    width: Dimension
    height: Dimension
    encoding: Encoding
    data: Annotated[memoryview, Meta(description="Pixels row-major, no padding (bgr8/rgb8/mono8), or a JPEG file.")]
    stream: Annotated[OptionalName, Meta(description="Random id of this camera run; lossless credits refer to it.")] = (
        ""
    )
    assignee: Annotated[
        OptionalName, Meta(description="Lossless mode: the consumer this frame is for. Empty: for everyone (live).")
    ] = ""
    publish_ns: Annotated[NonNegInt, Meta(description="When the camera published it, after reading and encoding.")] = 0
    read_ns: Annotated[
        NonNegInt,
        Meta(description="Wall clock when the camera read it (0: same as stamp_ns); latencies are measured from it."),
    ] = 0


class FrameHeader(Struct, array_like=True):
    """Sent as the Zenoh attachment of every Frame, so that consumers that only count frames
    (the monitor) or filter them (lossless replicas) never copy or decode the pixels.
    On the wire: a MessagePack array ``[seq, stamp_ns, assignee, stream, read_ns]``."""

    seq: int
    stamp_ns: int
    assignee: str = ""
    stream: str = ""
    read_ns: int = 0

    WIRE_ENCODING: ClassVar[str] = f"application/msgpack;{SCHEMA_PREFIX}FrameHeader/1"
    """The encoding of the header key (``vm/<cam>/header``), which carries it alone."""


def encode_header(header: FrameHeader) -> bytes:
    """A FrameHeader's bytes: the attachment of frames, depth and snapshots, and the header key."""
    return _ENCODER.encode(header)


_HEADER_DECODER = None


def decode_header(attachment: Any) -> FrameHeader | None:
    """The FrameHeader of a sample's attachment (a ``zenoh.ZBytes``), None if absent or malformed."""
    global _HEADER_DECODER
    if attachment is None:
        return None
    if _HEADER_DECODER is None:
        _HEADER_DECODER = msgspec.msgpack.Decoder(FrameHeader)
    try:
        return _HEADER_DECODER.decode(attachment.to_bytes())
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None


# 3D, where a camera has depth (absent, and not sent, otherwise). Frames are tf frame ids.
Vec3 = Annotated[list[float], Meta(min_length=3, max_length=3)]
Vec2 = Annotated[list[float], Meta(min_length=2, max_length=2)]
FrameId = Printable128
PositionM = Annotated[
    Vec3 | None, Meta(description="Box centre (x, y, z) in metres in ``position_frame``; absent without depth.")
]
SizeM = Annotated[Vec2 | None, Meta(description="Width and height in metres at the box's depth.")]
PositionFrame = Annotated[
    FrameId,
    Meta(
        description="tf frame of ``position_m``: the base frame, or without extrinsics the camera's"
        " optical frame (x right, y down, z forward)."
    ),
]
DepthConfidence = Annotated[float, Meta(ge=0.0, le=1.0, description="How solid the depth under the box was (0..1).")]


class Detection(Struct, kw_only=True, omit_defaults=True):
    class_id: NonNegInt
    label: Label
    score: Annotated[float, Meta(ge=0.0, le=1.0)]
    box: Box
    position_m: PositionM = None
    size_m: SizeM = None
    position_frame: PositionFrame = ""
    depth_confidence: DepthConfidence = 0.0


FrameRef = Annotated[NonNegInt, Meta(description="The frame's seq.")]
FrameStamp = Annotated[NonNegInt, Meta(description="The frame's capture time (ns since the Unix epoch).")]


class FrameResult(Message, kw_only=True):
    """Base of the messages about one frame (Detections, Tracks, Motion): which frame it was."""

    camera_id: Name
    seq: FrameRef
    stamp_ns: FrameStamp
    stream: Annotated[
        OptionalName, Meta(description="The frame's camera run (``Frame.stream``): seqs restart with a new run.")
    ] = ""


class Detections(FrameResult, kw_only=True):
    """The objects a detector found in one frame, boxes in the frame's pixels."""

    width: Annotated[Dimension, Meta(description="The frame's width in pixels.")]
    height: Annotated[Dimension, Meta(description="The frame's height in pixels.")]
    model: Annotated[Printable128, Meta(description="Model name (its file stem).")]
    instance: Annotated[Name, Meta(description="The detector instance that produced it.")]
    preprocess_ms: Annotated[float, Meta(description="Letterbox and tensor preparation time.")]
    inference_ms: Annotated[float, Meta(description="onnxruntime run time.")]
    postprocess_ms: Annotated[float, Meta(description="Decoding and NMS time.")]
    publish_ns: Annotated[NonNegInt, Meta(description="When the detector published it.")]
    frame_read_ns: Annotated[NonNegInt, Meta(description="``Frame.read_ns`` of the input (0: use stamp_ns).")] = 0
    skipped: Annotated[
        bool,
        Meta(
            description="Not inferred (``--motion-gate``): nothing moved and no track was active, so"
            " ``detections`` is empty by design; the tracker predicts through it."
        ),
    ] = False
    detections: Annotated[list[Detection], Meta(max_length=MAX_OBJECTS)]


class Motion(FrameResult, kw_only=True):
    """Where one frame changed against the background, from the motion stage; one per frame
    it processes (newest wins: under load a frame may have none)."""

    width: Annotated[Dimension, Meta(description="The frame's width in pixels.")]
    height: Annotated[Dimension, Meta(description="The frame's height in pixels.")]
    boxes: Annotated[
        Annotated[list[Box], Meta(max_length=64)],
        Meta(description="Moving regions, largest first; empty: nothing moved."),
    ]
    moving_fraction: Annotated[
        Annotated[float, Meta(ge=0.0, le=1.0)], Meta(description="Share of the (unmasked) pixels that changed.")
    ]
    edge_density: Annotated[
        Annotated[float, Meta(ge=0.0, le=1.0)] | None,
        Meta(description="Share of Canny edge pixels; absent unless the stage computes it."),
    ] = None
    motion_ms: Annotated[float, Meta(description="The stage's time on this frame.")] = 0.0
    publish_ns: Annotated[NonNegInt, Meta(description="When the motion stage published it.")] = 0


TrackState = Literal["tracked", "lost"]


class Track(Struct, kw_only=True, omit_defaults=True):
    track_id: Annotated[NonNegInt, Meta(description="Unique per camera and tracker run; never reused.")]
    class_id: NonNegInt
    label: Label
    score: float
    box: Box
    velocity: Annotated[list[float], Meta(min_length=2, max_length=2, description="Box-centre velocity in px/s.")]
    age_s: Annotated[float, Meta(description="Seconds since the object was first seen.")]
    hits: Annotated[NonNegInt, Meta(description="Frames in which a detection matched this track.")]
    state: Annotated[TrackState, Meta(description="'lost': not matched in this frame; the box is predicted.")]
    position_m: PositionM = None
    size_m: SizeM = None
    position_frame: PositionFrame = ""
    depth_confidence: DepthConfidence = 0.0
    velocity_m: Annotated[
        Vec3 | None, Meta(description="Velocity in m/s in ``position_frame``; absent until seen twice in 3D.")
    ] = None
    object_id: Annotated[
        int, Meta(description="Cross-camera object: several cameras' tracks of one object share it (-1: no 3D).")
    ] = -1


class Tracks(FrameResult, kw_only=True):
    """The confirmed tracks after one frame's detections were applied."""

    detections_publish_ns: Annotated[
        NonNegInt, Meta(description="``Detections.publish_ns`` of the input, for per-stage latency.")
    ]
    tracking_ms: float
    publish_ns: NonNegInt
    frame_read_ns: Annotated[NonNegInt, Meta(description="``Frame.read_ns`` of the input (0: use stamp_ns).")] = 0
    tracks: Annotated[list[Track], Meta(max_length=MAX_OBJECTS)]


EventKind = Literal["new", "update", "end"]
TrackerRun = Annotated[
    str,
    Meta(
        pattern=f"^{_NAME_BODY}(#[A-Za-z0-9]{{1,16}})?$(?!\\n)",
        max_length=NAME_MAX + 17,
        description="Tracker instance and run (``<instance>#<run>``).",
    ),
]


class TrackEvent(Message, kw_only=True):
    """An object's lifecycle: one ``new``, rate-limited ``update``s, one ``end``."""

    camera_id: Name
    event_id: Annotated[
        NonNegInt, Meta(description="Rises by one per event of a tracker run; a gap means a lost event.")
    ]
    tracker: Annotated[TrackerRun, Meta(description="With ``event_id`` it names an event.")]
    kind: EventKind
    track_id: NonNegInt
    class_id: NonNegInt
    label: Label
    seq: NonNegInt
    stamp_ns: NonNegInt
    first_seen_ns: NonNegInt
    last_seen_ns: NonNegInt
    frames_seen: NonNegInt
    best_score: float
    best_box: Box
    best_seq: NonNegInt
    publish_ns: NonNegInt
    thumbnail_jpeg: Annotated[bytes, Meta(max_length=MAX_THUMBNAIL_BYTES)] = b""
    thumbnail_note: Annotated[
        str,
        Meta(
            max_length=200,
            description=(
                "Why the event has no thumbnail ('' when it has one, or thumbnails are off), e.g. 'the camera"
                " no longer held frame 412 (3 tries)'; a later event of the object carries the crop once one came."
            ),
        ),
    ] = ""
    object_id: Annotated[
        int, Meta(description="Cross-camera object id, where cameras share a base frame (-1: no 3D).")
    ] = -1
    cameras: Annotated[
        Annotated[list[Name], Meta(max_length=64)],
        Meta(
            description=(
                "Every camera that saw the object, first one first (several where overlapping cameras saw one object)."
            )
        ),
    ] = []
    position_m: PositionM = None
    position_frame: PositionFrame = ""
    current_zones: Annotated[
        list[Name], Meta(max_length=64, description="Zones the object is in now (the settings' [[zones]]).")
    ] = []
    entered_zones: Annotated[
        list[Name], Meta(max_length=64, description="Zones the object has entered, in the order declared.")
    ] = []


ZoneEventKind = Literal["enter", "exit", "loiter", "cross"]


class ZoneEvent(Message, kw_only=True):
    """An object entering, leaving or loitering in a zone, or crossing a line (``vm/<cam>/zones``).

    Zones and lines are the settings' ``[[zones]]`` and ``[[lines]]``; the tracker raises these
    from its tracks (services/zones/engine.py), so they share its media time and lossless
    determinism."""

    camera_id: Name
    tracker: TrackerRun
    kind: ZoneEventKind
    zone: Annotated[Name, Meta(description="The zone's or line's name.")]
    direction: Annotated[
        Literal["", "in", "out"],
        Meta(description="A crossing's direction: 'in' is from the left of start→end to its right."),
    ] = ""
    track_id: NonNegInt
    object_id: Annotated[int, Meta(description="Cross-camera object (-1: none); one object in a ground zone.")] = -1
    label: Label
    seq: NonNegInt
    stamp_ns: NonNegInt
    dwell_s: Annotated[float, Meta(ge=0, description="Seconds inside (exit, loiter); 0 for enter and cross.")] = 0.0
    speed_mps: Annotated[float, Meta(description="Ground speed in m/s where known (-1: unknown).")] = -1.0
    publish_ns: NonNegInt = 0


class Credit(Message, kw_only=True):
    """Lossless flow control, consumer → camera. See docs/protocol.md, "Credits"."""

    camera_id: Name
    consumer: Annotated[
        Name, Meta(description="Stable id of the consumer instance; frames for it carry it as ``assignee``.")
    ]
    free: Annotated[
        int,
        Meta(ge=0, le=1024, description=("Frames the consumer can take now, beyond those it holds or is processing.")),
    ]
    stream: Annotated[
        OptionalName, Meta(description='The camera run that ``received`` counts ("" before the first frame).')
    ] = ""
    received: Annotated[
        NonNegInt, Meta(description="Frames of ``stream`` assigned to this consumer that it has received so far.")
    ] = 0
    done: Annotated[
        list[int], Meta(max_length=1024, description="Recently finished seqs (idempotent acknowledgements).")
    ] = []
    workers: Annotated[
        int,
        Meta(
            ge=1, le=64, description=("Frames it works on at once; the camera lets it hold at most this many plus one.")
        ),
    ] = 1


MAX_ACK_HELD = 1024
"""Seqs an Ack lists as held (the lowest ones): more than the camera keeps unretired."""


class Ack(Message, kw_only=True):
    """Lossless retirement, tracker → camera: the tracker has every frame below a watermark.

    Published on ``<prefix>/<camera>/ack`` after each checkpoint and refreshed a few times a
    second; every field is a state. See docs/protocol.md, "Exactly once"."""

    camera_id: Name
    stream: Annotated[Name, Meta(description="The camera run the watermarks are about.")]
    tracker_run: Annotated[
        Name,
        Meta(
            description="Changes on every tracker start: a new run restored a checkpoint and"
            " needs the detections after ``retired_below`` again."
        ),
    ]
    retired_below: Annotated[
        NonNegInt,
        Meta(
            description="Every seq below this is in the tracker's last checkpoint: the camera may forget those frames."
        ),
    ]
    applied_below: Annotated[
        NonNegInt,
        Meta(description="Every seq below this is applied (tracks published); the tracker waits for this one."),
    ]
    ended: Annotated[
        bool,
        Meta(description="The tracker has ended this run's tracks after its end of stream, and checkpointed that."),
    ] = False
    held: Annotated[
        Annotated[list[NonNegInt], Meta(max_length=MAX_ACK_HELD)] | None,
        Meta(
            description="The seqs at or above ``applied_below`` whose detections the tracker holds, waiting for"
            " an earlier one (None: not reported). A frame the camera counts as detected that stays out of this"
            " list is detected again: its detections went nowhere (a tracker that was not there yet)."
        ),
    ] = None


DepthEncoding = Literal["16UC1", "32FC1"]
DEPTH_BYTES = {"16UC1": 2, "32FC1": 4}


class DepthFrame(Message, kw_only=True):
    """A depth image aligned pixel for pixel to the colour Frame of the same camera, seq and stamp.
    Values are z along the optical axis; 0 (or NaN) is no reading."""

    camera_id: Name
    seq: Annotated[NonNegInt, Meta(description="The seq of its colour frame.")]
    stamp_ns: Annotated[NonNegInt, Meta(description="The stamp of its colour frame.")]
    stream: Annotated[OptionalName, Meta(description="The camera run of its colour frame.")] = ""
    width: Dimension
    height: Dimension
    encoding: Annotated[
        DepthEncoding, Meta(description="``16UC1``: millimetres, uint16; ``32FC1``: metres, float32 (little-endian).")
    ]
    data: Annotated[memoryview, Meta(description="Pixels row-major, no padding.")]
    publish_ns: NonNegInt = 0


class CameraInfo(Message, kw_only=True):
    """A camera's intrinsics (as sensor_msgs/CameraInfo) and its static extrinsics, published with
    its first frame and then about once a second."""

    camera_id: Name
    stamp_ns: NonNegInt
    width: Dimension
    height: Dimension
    fx: Annotated[float, Meta(gt=0)]
    fy: Annotated[float, Meta(gt=0)]
    cx: float
    cy: float
    distortion_model: Annotated[
        Literal["none", "plumb_bob", "rational_polynomial"],
        Meta(description="``plumb_bob``: k1 k2 p1 p2 k3; ``rational_polynomial``: k1 k2 p1 p2 k3 k4 k5 k6."),
    ] = "none"
    d: Annotated[
        Annotated[list[float], Meta(max_length=8)], Meta(description="Distortion coefficients, OpenCV's order.")
    ] = []
    frame_id: Annotated[FrameId, Meta(description="The optical frame (x right, y down, z forward) of the image.")] = ""
    base_frame_id: Annotated[
        FrameId, Meta(description="The frame ``base_from_optical`` maps into; empty: no extrinsics.")
    ] = ""
    base_from_optical: Annotated[
        Annotated[list[float], Meta(max_length=7)],
        Meta(
            description="Pose of the optical frame in"
            " the base frame, x y z qx qy qz qw (as tf2 static_transform_publisher); empty: none."
        ),
    ] = []

    @classmethod
    def of(cls, camera_id: str, stamp_ns: int, intr: Any, frame_id: str, transform: Any = None) -> CameraInfo:
        """From ``shared.geometry.Intrinsics`` (or anything with its fields) and, where the
        camera has extrinsics, a ``shared.geometry.StaticTransform`` from base to optical."""
        return cls(
            camera_id=camera_id,
            stamp_ns=stamp_ns,
            width=intr.width,
            height=intr.height,
            fx=intr.fx,
            fy=intr.fy,
            cx=intr.cx,
            cy=intr.cy,
            distortion_model=intr.distortion_model,
            d=list(intr.d),
            frame_id=transform.child_frame if transform else frame_id,
            base_frame_id=transform.parent_frame if transform else "",
            base_from_optical=transform.as_list() if transform else [],
        )


MAX_STATUS_ENTRIES = 16384
"""Counters or gauges in one Status (a tracker keeps some per camera and label); info: 1024."""
MAX_INFO_ENTRIES = 1024
MAX_INFO_CHARS = 1024
InfoValue = Annotated[str, Meta(pattern=PRINTABLE_PATTERN, max_length=MAX_INFO_CHARS)]
"""Longer info values, and entries beyond the caps, are cut by ``shared.service`` before sending."""
StatusKey = Annotated[str, Meta(pattern=PRINTABLE_PATTERN, max_length=256)]
"""Counter, gauge and info names: they may embed a camera id and a label (``unique.cam0.cell phone``)."""
ServiceKind = Literal["camera", "detector", "tracker", "monitor", "router", "tool", "motion", "bridge", "mqtt"]
ServiceState = Literal["starting", "ready", "end_of_stream", "stopping", "error"]


class Status(Message, kw_only=True):
    """Heartbeat every service publishes about once a second, and its stats reply."""

    service: ServiceKind
    instance: Name
    host: Printable255
    pid: int
    state: ServiceState
    started_ns: NonNegInt
    stamp_ns: NonNegInt
    counters: Annotated[dict[StatusKey, int], Meta(max_length=MAX_STATUS_ENTRIES)] = {}
    gauges: Annotated[dict[StatusKey, float], Meta(max_length=MAX_STATUS_ENTRIES)] = {}
    info: Annotated[
        dict[StatusKey, InfoValue],
        Meta(
            max_length=MAX_INFO_ENTRIES,
            description=("Free-form details: camera ids, model name, last error, end-of-stream seq."),
        ),
    ] = {}


MESSAGE_TYPES: tuple[type[Message], ...] = (
    Frame,
    Detections,
    Tracks,
    TrackEvent,
    Credit,
    Ack,
    Status,
    DepthFrame,
    CameraInfo,
    Motion,
    ZoneEvent,
)
M = TypeVar("M", bound=Message)
_BY_ENCODING = {t.wire_encoding(): t for t in MESSAGE_TYPES}
_ENCODER = msgspec.msgpack.Encoder()
_DECODERS = {t: msgspec.msgpack.Decoder(t) for t in MESSAGE_TYPES}


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected type; counted, never fatal."""


def encode(msg: Message) -> bytes:
    return _ENCODER.encode(msg)


def type_for_encoding(encoding: str) -> type[Message] | None:
    return _BY_ENCODING.get(encoding)


def decode(payload: Any, expected: type[M], encoding: str | None = None, max_bytes: int = MAX_PAYLOAD_BYTES) -> M:
    """Decode ``payload`` (bytes-like) as ``expected`` or raise DecodeError.

    The size limit is checked before any decoding; the semantic checks afterwards catch what
    the type system cannot (a frame whose data does not fit its size, a NaN box).
    """
    size = len(payload)
    if size > max_bytes:
        raise DecodeError(f"payload of {size} bytes is over the {max_bytes}-byte limit")
    if encoding is not None and encoding != expected.wire_encoding():
        raise DecodeError(f"expected {expected.wire_encoding()}, got {encoding!r}")
    try:
        msg = cast("M", _DECODERS[expected].decode(payload))
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise DecodeError(f"{expected.__name__}: {exc}") from None
    check = _CHECKS.get(expected)
    if check is not None:
        check(msg)
    return msg


def _check_frame(frame: Frame) -> None:
    channels = CHANNELS.get(frame.encoding)
    if channels is not None:
        expected = frame.width * frame.height * channels
        if len(frame.data) != expected:
            raise DecodeError(
                f"Frame: {frame.width}x{frame.height} {frame.encoding} needs {expected} bytes, got {len(frame.data)}"
            )
    elif len(frame.data) < 4 or bytes(frame.data[:2]) != b"\xff\xd8":
        raise DecodeError("Frame: jpeg data does not start with a JPEG marker")


def _check_box(box: list[float], width: int, height: int, what: str) -> None:
    x1, y1, x2, y2 = box
    if not all(math.isfinite(v) for v in box):
        raise DecodeError(f"{what}: box {box} is not finite")
    if x2 < x1 or y2 < y1 or x1 < -1 or y1 < -1 or x2 > width + 1 or y2 > height + 1:
        raise DecodeError(f"{what}: box {box} is inverted or outside {width}x{height}")


def _check_detections(msg: Detections) -> None:
    # MessagePack carries up to uint64; the tracker holds stamps and classes in int64 arrays.
    if msg.stamp_ns > INT64_MAX or any(det.class_id > INT64_MAX for det in msg.detections):
        raise DecodeError("Detections: stamp_ns or class_id beyond int64")
    for det in msg.detections:
        if not math.isfinite(det.score):
            raise DecodeError(f"Detections: score {det.score} is not finite")
        _check_box(det.box, msg.width, msg.height, "Detections")
        _check_3d(det.position_m, "Detections")
        _check_3d(det.size_m, "Detections")


def _check_tracks(msg: Tracks) -> None:
    for track in msg.tracks:
        if not all(math.isfinite(v) for v in (*track.box, *track.velocity, track.score)):
            raise DecodeError("Tracks: non-finite value")
        for values in (track.position_m, track.size_m, track.velocity_m):
            _check_3d(values, "Tracks")


def _check_event(msg: TrackEvent) -> None:
    if not all(math.isfinite(v) for v in (*msg.best_box, msg.best_score)):
        raise DecodeError("TrackEvent: non-finite value")
    if msg.last_seen_ns < msg.first_seen_ns:
        raise DecodeError("TrackEvent: last_seen_ns before first_seen_ns")


def _check_3d(values: list[float] | None, what: str) -> None:
    if values is not None and not all(math.isfinite(v) for v in values):
        raise DecodeError(f"{what}: non-finite 3D value")


def _check_depth(msg: DepthFrame) -> None:
    expected = msg.width * msg.height * DEPTH_BYTES[msg.encoding]
    if len(msg.data) != expected:
        raise DecodeError(
            f"DepthFrame: {msg.width}x{msg.height} {msg.encoding} needs {expected} bytes, got {len(msg.data)}"
        )


def _check_camera_info(msg: CameraInfo) -> None:
    if not all(math.isfinite(v) for v in (msg.fx, msg.fy, msg.cx, msg.cy, *msg.d, *msg.base_from_optical)):
        raise DecodeError("CameraInfo: non-finite value")
    if len(msg.base_from_optical) not in (0, 7) or (msg.base_from_optical and not any(msg.base_from_optical[3:])):
        raise DecodeError("CameraInfo: base_from_optical needs x y z qx qy qz qw (a non-zero quaternion)")


def _check_zone_event(msg: ZoneEvent) -> None:
    if not (math.isfinite(msg.dwell_s) and math.isfinite(msg.speed_mps)):
        raise DecodeError("ZoneEvent: non-finite value")


def _check_motion(msg: Motion) -> None:
    for box in msg.boxes:
        _check_box(box, msg.width, msg.height, "Motion")
    if not math.isfinite(msg.motion_ms):
        raise DecodeError("Motion: non-finite value")


_CHECKS: dict[type, Callable[[Any], None]] = {
    Frame: _check_frame,
    Detections: _check_detections,
    Tracks: _check_tracks,
    Motion: _check_motion,
    ZoneEvent: _check_zone_event,
    TrackEvent: _check_event,
    DepthFrame: _check_depth,
    CameraInfo: _check_camera_info,
}


def json_schema() -> dict:
    """JSON Schema of every message, keyed by schema name under ``$defs``."""
    _, components = msgspec.json.schema_components(MESSAGE_TYPES, ref_template="#/$defs/{name}")
    for t in MESSAGE_TYPES:
        components[t.__name__]["x-visionmesh-encoding"] = t.wire_encoding()
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "visionmesh messages",
        "$defs": components,
    }


def to_builtins(msg: Message, summarize_data: bool = True) -> dict:
    """A JSON-friendly dict, with frame pixels summarised (for echo, logs and docs)."""
    out = msgspec.to_builtins(msg, enc_hook=_enc_hook)
    out["type"] = type(msg).__name__
    if summarize_data:
        for field in ("data", "thumbnail_jpeg"):
            raw = getattr(msg, field, None)
            if raw is not None:
                out[field] = f"<{len(raw)} bytes>"
    return out


def _enc_hook(obj: Any) -> Any:
    if isinstance(obj, memoryview):
        return bytes(obj)
    raise NotImplementedError(type(obj))
