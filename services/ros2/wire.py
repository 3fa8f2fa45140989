"""How ROS 2 talks over Zenoh, as pure functions: data keys, liveliness tokens, attachments, GIDs,
QoS strings and type-hash fields. No session, no I/O.

Two key schemes, kept apart on purpose:

- ``rmw_zenoh`` (the RMW ROS 2 ships): data on ``<domain>/<topic>/<dds type>/<type hash>``, a
  33-byte attachment on every sample, and the ROS graph in liveliness tokens under
  ``@ros2_lv/<domain>/...`` (see docs/ros2.md and rmw_zenoh's docs/design.md).
- ``ros2dds`` (zenoh-bridge-ros2dds, for robots on a DDS RMW): data on the bare topic
  (``cam0/detections``), the same CDR payload, no attachment and no tokens of ours.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, fields, replace
from typing import Literal, get_args

import xxhash

Distro = Literal["humble", "jazzy", "kilted", "rolling"]
Scheme = Literal["rmw_zenoh", "ros2dds"]
AttachmentForm = Literal["positional", "keyed"]
DISTROS: tuple[str, ...] = get_args(Distro)
SCHEMES: tuple[str, ...] = get_args(Scheme)
ATTACHMENTS: tuple[str, ...] = get_args(AttachmentForm)
HASH_NOT_SUPPORTED = "TypeHashNotSupported"
"""What Humble puts where Iron and later put the RIHS01 hash."""
LIVELINESS_ROOT = "@ros2_lv"
ENTITY_KINDS = ("NN", "MP", "MS", "SS", "SC")
"""Node, message publisher, message subscriber, service server, service client."""
_SEGMENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


# -- names ------------------------------------------------------------------------------------
def dds_type(typename: str) -> str:
    """``sensor_msgs/msg/Image`` -> ``sensor_msgs::msg::dds_::Image_``."""
    pkg, kind, name = typename.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_type(dds: str) -> str:
    """``sensor_msgs::msg::dds_::Image_`` -> ``sensor_msgs/msg/Image``."""
    pkg, kind, _, name = dds.split("::")
    return f"{pkg}/{kind}/{name.removesuffix('_')}"


def hash_field(distro: str, rihs01: str) -> str:
    """The type-hash field of keys and tokens: RIHS01 on Iron and later, none on Humble."""
    if distro not in DISTROS:
        raise ValueError(f"unknown distro {distro!r}: one of {', '.join(DISTROS)}")
    return HASH_NOT_SUPPORTED if distro == "humble" else rihs01


def resolve_topic(name: str, namespace: str = "/", remap: dict[str, str] | None = None) -> str:
    """The fully qualified topic: a relative ``name`` goes under ``namespace``, then remapping
    (fully qualified ``from -> to``) applies. ValueError for a name ROS would reject."""
    namespace = "/" + namespace.strip("/")
    full = name if name.startswith("/") else namespace.rstrip("/") + "/" + name
    full = "/" + "/".join(p for p in full.split("/") if p)
    full = (remap or {}).get(full, full)
    if full == "/" or not all(_SEGMENT.match(p) for p in full[1:].split("/")):
        raise ValueError(f"invalid ROS topic name {name!r} (resolved {full!r})")
    return full


def ros_name(name: str) -> str:
    """A visionmesh id (letters, digits, ``_.-``) as a ROS name segment: other characters become
    ``_``, and one starting with a digit gets a leading ``_`` (``front-1`` -> ``front_1``)."""
    out = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return "_" + out if out[:1].isdigit() else out


def parse_remaps(entries: list[str]) -> dict[str, str]:
    """``['/cam0/detections:=/robot/dets']`` -> ``{'/cam0/detections': '/robot/dets'}``."""
    out = {}
    for entry in entries:
        src, sep, dst = entry.partition(":=")
        if not sep or not src.startswith("/") or not dst.startswith("/"):
            raise ValueError(f"bad remap {entry!r}: expected /FROM:=/TO (fully qualified topics)")
        out[src] = dst
    return out


def data_key(scheme: str, domain: int, topic: str, typename: str, type_hash: str) -> str:
    """The Zenoh key of ``topic``'s samples; ``type_hash`` is the distro's field (hash_field)."""
    bare = topic.strip("/")
    if scheme == "ros2dds":
        return bare
    if scheme != "rmw_zenoh":
        raise ValueError(f"unknown scheme {scheme!r}: one of {', '.join(SCHEMES)}")
    return f"{domain}/{bare}/{dds_type(typename)}/{type_hash}"


# -- liveliness tokens --------------------------------------------------------------------------
def escape(field: str) -> str:
    """A token field: every ``/`` becomes ``%``; an empty field is ``%``."""
    return field.replace("/", "%") or "%"


def unescape(field: str) -> str:
    return field.replace("%", "/")


@dataclass(frozen=True)
class Token:
    """One entity of the ROS graph. Node tokens (``NN``) have 9 fields and an endpoint's 13:
    ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/<enclave>/<namespace>/<node>``, then for
    endpoints ``/<topic>/<dds type>/<type hash>/<qos>``.
    Names are kept unescaped here (``/cam0/detections``)."""

    domain: int
    zid: str
    nid: int
    eid: int
    kind: str
    enclave: str = "/"
    namespace: str = "/"
    node: str = ""
    topic: str = ""
    dds_type: str = ""
    type_hash: str = ""
    qos: str = ""

    def key(self) -> str:
        head = [
            LIVELINESS_ROOT,
            str(self.domain),
            self.zid,
            str(self.nid),
            str(self.eid),
            self.kind,
            escape(self.enclave),
            escape(self.namespace),
            escape(self.node),
        ]
        if self.kind == "NN":
            return "/".join(head)
        return "/".join(head + [escape(self.topic), self.dds_type, self.type_hash, self.qos])

    def gid(self) -> bytes:
        """The endpoint's 16-byte GID: XXH3-128 (seed 0) of its token, little endian."""
        return gid(self.key())

    @classmethod
    def parse(cls, key: str) -> Token:
        """The token ``key`` names; ValueError if it is not a valid node or endpoint token.
        A 14th field (newer Rolling's ``backends:...``) is accepted and ignored."""
        parts = str(key).split("/")
        if parts[0] != LIVELINESS_ROOT or len(parts) not in (9, 13, 14):
            raise ValueError(f"not a ROS 2 liveliness token: {key}")
        kind = parts[5]
        if kind not in ENTITY_KINDS or (kind == "NN") != (len(parts) == 9) or "" in parts[:13]:
            raise ValueError(f"not a ROS 2 liveliness token: {key}")
        try:
            domain, nid, eid = int(parts[1]), int(parts[3]), int(parts[4])
        except ValueError:
            raise ValueError(f"not a ROS 2 liveliness token (ids): {key}") from None
        enclave, namespace, node = (unescape(p) for p in parts[6:9])
        node_token = cls(domain, parts[2], nid, eid, kind, enclave, namespace, node)
        if kind == "NN":
            return node_token
        dds_type, type_hash, qos = parts[10:13]
        return replace(node_token, topic=unescape(parts[9]), dds_type=dds_type, type_hash=type_hash, qos=qos)


def type_hash_conflict(ours: Token, remote: Token) -> bool:
    """True if ``remote`` (another session's endpoint) is on our topic with another type hash:
    its data key differs from ours, so the two never exchange a sample."""
    return (
        remote.kind in ("MP", "MS")
        and remote.zid != ours.zid
        and remote.domain == ours.domain
        and remote.topic == ours.topic
        and remote.type_hash != ours.type_hash
    )


def gid(token_key: str) -> bytes:
    return xxhash.xxh3_128_intdigest(token_key.encode()).to_bytes(16, "little")


# -- attachments ----------------------------------------------------------------------------------
_KEYED_NAMES = (b"sequence_number", b"source_timestamp", b"source_gid")


def attachment(seq: int, stamp_ns: int, source_gid: bytes, form: str = "positional") -> bytes:
    """What an rmw_zenoh subscriber needs on every sample.

    positional (current rmw_zenoh), 33 bytes: int64 seq | int64 source time | 0x10 | 16-byte GID.
    keyed (Humble <= 0.1.1, Jazzy <= 0.2.3): each value preceded by its name, length-prefixed."""
    if len(source_gid) != 16:
        raise ValueError("a GID is 16 bytes")
    if form == "positional":
        return struct.pack("<qqB", seq, stamp_ns, 16) + source_gid
    if form != "keyed":
        raise ValueError(f"unknown attachment form {form!r}: one of {', '.join(ATTACHMENTS)}")
    seq_name, time_name, gid_name = (bytes([len(n)]) + n for n in _KEYED_NAMES)
    return seq_name + struct.pack("<q", seq) + time_name + struct.pack("<q", stamp_ns) + gid_name + b"\x10" + source_gid


def parse_attachment(buf: bytes) -> tuple[int, int, bytes]:
    """``(seq, source time ns, gid)`` from either form; ValueError for anything else."""
    buf = bytes(buf)
    if len(buf) == 33 and buf[16] == 16:
        seq, stamp = struct.unpack_from("<qq", buf)
        return seq, stamp, buf[17:]
    values: list[int] = []
    source_gid = b""
    pos = 0
    try:
        for name in _KEYED_NAMES:
            if buf[pos] != len(name) or buf[pos + 1 : pos + 1 + len(name)] != name:
                raise ValueError
            pos += 1 + len(name)
            if name == b"source_gid":
                if buf[pos] != 16 or len(buf) != pos + 17:
                    raise ValueError
                source_gid = buf[pos + 1 :]
            else:
                values.append(struct.unpack_from("<q", buf, pos)[0])
                pos += 8
    except (ValueError, IndexError, struct.error):
        raise ValueError(f"not an rmw_zenoh attachment ({len(buf)} bytes)") from None
    return values[0], values[1], source_gid


# -- QoS --------------------------------------------------------------------------------------
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2


@dataclass(frozen=True)
class QoS:
    """rmw_zenoh's QoS token field; None leaves a value empty (rmw_zenoh's default)::

    reliability:durability:history,depth:deadline_s,deadline_ns:lifespan_s,lifespan_ns:
    liveliness,lease_s,lease_ns   (one line, no space)
    """

    reliability: int | None = None
    durability: int | None = None
    history: int | None = None
    depth: int | None = None
    deadline_s: int | None = None
    deadline_ns: int | None = None
    lifespan_s: int | None = None
    lifespan_ns: int | None = None
    liveliness: int | None = None
    lease_s: int | None = None
    lease_ns: int | None = None

    def encode(self) -> str:
        v = ["" if x is None else str(x) for x in (getattr(self, f.name) for f in fields(self))]
        return f"{v[0]}:{v[1]}:{v[2]},{v[3]}:{v[4]},{v[5]}:{v[6]},{v[7]}:{v[8]},{v[9]},{v[10]}"

    @classmethod
    def parse(cls, text: str) -> QoS:
        groups = text.split(":")
        shape = [1, 1, 2, 2, 2, 3]
        values = [g.split(",") for g in groups]
        if len(groups) != 6 or [len(v) for v in values] != shape:
            raise ValueError(f"not an rmw_zenoh QoS string: {text!r}")
        try:
            flat = [int(x) if x else None for v in values for x in v]
        except ValueError:
            raise ValueError(f"not an rmw_zenoh QoS string: {text!r}") from None
        return cls(*flat)


def qos(reliable: bool, depth: int) -> QoS:
    """Keep-last ``depth``, volatile, reliable or best effort, written out in full (the default
    durability changed between rmw_zenoh releases)."""
    return QoS(RELIABLE if reliable else BEST_EFFORT, VOLATILE, KEEP_LAST, depth)
