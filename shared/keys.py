"""Every Zenoh key expression visionmesh uses, built in one place.

Layout (prefix ``vm`` by default, so two deployments can share a router)::

    <prefix>/<camera>/frame | detections | tracks | events | credit | ack | header
    <prefix>/<camera>/depth | camera_info  depth aligned to the frames, intrinsics and extrinsics
    <prefix>/<camera>/frame/<consumer>    the frames assigned to one consumer: lossless, and live
                                          with two or more detector replicas (each its own seqs)
    <prefix>/<camera>/snapshot            camera's queryable: a recent frame, or a crop of it
    <prefix>/<camera>/motion | filtered   motion stage: Motion per frame; mono8 Frames of --filters
    <prefix>/<camera>/zones               tracker: ZoneEvents (enter, exit, loiter, cross)
    <prefix>/<camera>/events/history      tracker's event-history queryable
    <prefix>/svc/<service>/<instance>     liveliness token, declared once ready
    <prefix>/svc/<service>/<instance>/status   Status heartbeat (pub)
    <prefix>/svc/<service>/<instance>/stats    Status on request (queryable)
    <prefix>/monitor/stats                the monitor's aggregated stats (queryable)
"""

from __future__ import annotations

import re
from dataclasses import dataclass

STREAMS = (
    "frame",
    "detections",
    "tracks",
    "events",
    "credit",
    "ack",
    "header",
    "depth",
    "camera_info",
    "motion",
    "filtered",
    "zones",
)
RESERVED = {"svc", "monitor"}
NAME_MAX = 64
# The one rule for a name that becomes a key chunk (camera ids, instances, streams, consumers),
# also enforced at decode by the message schema. ``(?!\n)``: Python's ``$`` also matches before a
# final newline; JSON Schema's does not, so the lookahead only closes that gap.
NAME_PATTERN = rf"^[A-Za-z0-9][A-Za-z0-9_.-]{{0,{NAME_MAX - 1}}}$(?!\n)"
_NAME = re.compile(NAME_PATTERN)


def check_name(value: str, what: str) -> str:
    """A key chunk must not contain Zenoh's wildcard or separator characters."""
    if not _NAME.search(value):
        raise ValueError(
            f"invalid {what} {value!r}: use letters, digits, '_', '.', '-'"
            " (at most 64, starting with a letter or digit)"
        )
    return value


def check_prefix(prefix: str) -> str:
    for chunk in prefix.split("/"):
        check_name(chunk, "key prefix chunk")
    return prefix


def check_camera_id(camera_id: str) -> str:
    check_name(camera_id, "camera id")
    if camera_id in RESERVED:
        raise ValueError(f"invalid camera id {camera_id!r}: reserved ({', '.join(sorted(RESERVED))})")
    return camera_id


@dataclass(frozen=True)
class Keys:
    prefix: str = "vm"

    def __post_init__(self) -> None:
        check_prefix(self.prefix)

    def stream(self, camera: str, stream: str) -> str:
        """``camera`` may be ``*`` to match every camera."""
        if stream not in STREAMS:
            raise ValueError(f"unknown stream {stream!r}")
        return f"{self.prefix}/{camera}/{stream}"

    def frame(self, camera: str = "*") -> str:
        return self.stream(camera, "frame")

    def detections(self, camera: str = "*") -> str:
        return self.stream(camera, "detections")

    def tracks(self, camera: str = "*") -> str:
        return self.stream(camera, "tracks")

    def events(self, camera: str = "*") -> str:
        return self.stream(camera, "events")

    def credit(self, camera: str = "*") -> str:
        return self.stream(camera, "credit")

    def motion(self, camera: str = "*") -> str:
        return self.stream(camera, "motion")

    def filtered(self, camera: str = "*") -> str:
        return self.stream(camera, "filtered")

    def depth(self, camera: str = "*") -> str:
        return self.stream(camera, "depth")

    def camera_info(self, camera: str = "*") -> str:
        return self.stream(camera, "camera_info")

    def zones(self, camera: str = "*") -> str:
        """ZoneEvents: objects entering, leaving, loitering in zones and crossing lines."""
        return self.stream(camera, "zones")

    def ack(self, camera: str = "*") -> str:
        return self.stream(camera, "ack")

    def header(self, camera: str = "*") -> str:
        """Every frame's FrameHeader alone, for consumers that count frames but need no pixels."""
        return self.stream(camera, "header")

    def assigned_frame(self, camera: str = "*", consumer: str = "*") -> str:
        """The frames one consumer was assigned (lossless, or a live replica's seqs); no one else
        receives their bytes."""
        return f"{self.frame(camera)}/{consumer}"

    def parse_frame(self, key: str) -> tuple[str, str]:
        """``(camera, consumer)`` of a frame key: ``consumer`` is "" on ``<prefix>/<camera>/frame``,
        the assignee's name on ``<prefix>/<camera>/frame/<consumer>``; ValueError for anything else."""
        parts = str(key).split("/")
        base = self.prefix.split("/")
        rest = parts[len(base) :]
        if parts[: len(base)] != base or len(rest) not in (2, 3) or rest[1] != "frame" or "" in rest:
            raise ValueError(f"not a visionmesh frame key: {key}")
        return rest[0], rest[2] if len(rest) == 3 else ""

    def snapshot(self, camera: str = "*") -> str:
        return f"{self.prefix}/{camera}/snapshot"

    def event_history(self, camera: str = "*") -> str:
        return f"{self.prefix}/{camera}/events/history"

    def liveliness(self, service: str = "*", instance: str = "*") -> str:
        return f"{self.prefix}/svc/{service}/{instance}"

    def status(self, service: str = "*", instance: str = "*") -> str:
        return f"{self.liveliness(service, instance)}/status"

    def stats(self, service: str = "*", instance: str = "*") -> str:
        return f"{self.liveliness(service, instance)}/stats"

    def monitor_stats(self) -> str:
        return f"{self.prefix}/monitor/stats"

    def parse(self, key: str) -> tuple[str, str]:
        """``(camera, stream)`` of a per-camera key; ValueError for anything else."""
        parts = str(key).split("/")
        base = self.prefix.split("/")
        if parts[: len(base)] != base or len(parts) != len(base) + 2 or parts[-1] not in STREAMS:
            raise ValueError(f"not a visionmesh camera key: {key}")
        return parts[-2], parts[-1]

    def parse_service(self, key: str) -> tuple[str, str]:
        """``(service, instance)`` of a liveliness/status/stats key."""
        parts = str(key).split("/")
        base = self.prefix.split("/")
        rest = parts[len(base) :]
        if parts[: len(base)] != base or len(rest) < 3 or rest[0] != "svc":
            raise ValueError(f"not a visionmesh service key: {key}")
        return rest[1], rest[2]
