"""A ROS 2 node made of Zenoh entities: the thin shell over wire.py that the bridge and the ROS
camera source share. It declares the node's liveliness token, and for each publisher or
subscriber its data key, its token (so ``ros2 node list``/``topic info`` see it) and, for
publishers, its GID and sequence numbers for the attachment."""

from __future__ import annotations

import itertools
import os
import threading
import time
from dataclasses import dataclass
from typing import Any

import zenoh
import zenoh.ext

from services.ros2 import wire
from shared import rosmsg

LATCHED_HEARTBEAT_S = 0.5
"""rmw_zenoh's sample-miss heartbeat period for reliable transient-local publishers."""
_IDS = itertools.count(1)
"""Node and entity ids: rmw_zenoh only needs them unique within a session."""


def default_domain() -> int:
    """``$ROS_DOMAIN_ID``, else 0 (as ROS itself)."""
    try:
        return int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
    except ValueError:
        return 0


@dataclass(frozen=True)
class NodeConfig:
    domain: int = 0
    distro: str = "jazzy"
    scheme: str = "rmw_zenoh"
    attachment: str = "positional"
    namespace: str = "/"
    name: str = "visionmesh"
    enclave: str = "/"


class RosPublisher:
    """One ROS publisher: ``put`` sends CDR with the attachment rmw_zenoh subscribers require."""

    def __init__(self, node: RosNode, topic: str, typename: str, qos: wire.QoS):
        c = node.config
        self.topic, self.typename = topic, typename
        self.type_hash = wire.hash_field(c.distro, rosmsg.type_hash(typename, distro=c.distro))
        self.key = wire.data_key(c.scheme, c.domain, topic, typename, self.type_hash)
        self.token = node.entity_token("MP", topic, typename, self.type_hash, qos)
        self.gid = self.token.gid()
        self.attachment_form = None if c.scheme == "ros2dds" else c.attachment
        self.seq = 0
        self._lock = threading.Lock()
        # Reliable topics wait for a busy link rather than drop (a loaded host misses zenoh's 1 ms
        # before-drop wait now and then); best-effort ones (images) drop: the next frame is better.
        reliable = qos.reliability == wire.RELIABLE
        congestion = zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP
        reliability = zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT
        self.latched = qos.durability == wire.TRANSIENT_LOCAL
        self._last: tuple[bytes, bytes | None] | None = None
        self._queryable: zenoh.Queryable | None = None
        self._plain: zenoh.Publisher | None = None
        """The publisher of a volatile topic (matching status); None for a latched one."""
        self._pub: zenoh.Publisher | zenoh.ext.AdvancedPublisher
        if self.latched:
            # Transient local as rmw_zenoh does it (rmw_publisher_data.cpp): an advanced publisher
            # that keeps the last `depth` samples for late subscribers' history queries, detectable
            # through liveliness, with sporadic heartbeats when reliable. A plain queryable on the
            # data key answers older querying subscribers (the publication-cache pattern).
            self._pub = zenoh.ext.declare_advanced_publisher(
                node.session,
                self.key,
                express=True,
                congestion_control=congestion,
                reliability=reliability,
                publisher_detection=True,
                cache=zenoh.ext.CacheConfig(max_samples=qos.depth or 1),
                sample_miss_detection=zenoh.ext.MissDetectionConfig(
                    heartbeat=None, sporadic_heartbeat=LATCHED_HEARTBEAT_S
                )
                if reliable
                else None,
            )
            self._queryable = node.session.declare_queryable(self.key, self._on_query)
        else:
            self._plain = node.session.declare_publisher(
                self.key, express=True, congestion_control=congestion, reliability=reliability
            )
            self._pub = self._plain
        self._liveliness = node.declare_token(self.token)

    def _on_query(self, query) -> None:
        last = self._last
        if last is not None:
            query.reply(self.key, last[0], attachment=last[1])

    def matched(self) -> bool:
        """True while some subscriber (a ROS one, or a bridge's) matches the data key; always for a
        transient-local publisher, whose samples are kept for subscribers yet to come."""
        if self._plain is None:
            return True
        # zenoh's stub says bool; eclipse-zenoh 1.10 returns a MatchingStatus
        status: Any = self._plain.matching_status
        return bool(status.matching)

    def on_matching(self, callback) -> None:
        """``callback(matching: bool)`` whenever that changes (runs on a Zenoh thread)."""
        if self._plain is not None:
            self._listener = self._plain.declare_matching_listener(lambda status: callback(status.matching))

    def put(self, payload, stamp_ns: int | None = None) -> int:
        """Send ``payload`` (CDR bytes-like); returns the sequence number it went with."""
        with self._lock:
            self.seq += 1
            seq = self.seq
        attachment = None
        if self.attachment_form is not None:
            stamp = time.time_ns() if stamp_ns is None else stamp_ns
            attachment = wire.attachment(seq, stamp, self.gid, self.attachment_form)
        if isinstance(payload, memoryview):  # rosbags' whole buffer: hand the bytearray over, no copy
            whole = isinstance(payload.obj, bytearray) and len(payload.obj) == payload.nbytes
            payload = payload.obj if whole else bytes(payload)
        if self.latched:
            self._last = (bytes(payload), attachment)
        self._pub.put(payload, attachment=attachment)
        return seq

    def close(self) -> None:
        if getattr(self, "_listener", None) is not None:
            self._listener.undeclare()
        if self._queryable is not None:
            self._queryable.undeclare()
        self._pub.undeclare()
        if self._liveliness is not None:
            self._liveliness.undeclare()


class RosNode:
    """The node token and its endpoints, on a session that reaches the robot's rmw_zenohd."""

    def __init__(self, session: zenoh.Session, config: NodeConfig):
        self.session = session
        self.config = config
        self.zid = str(session.zid())
        self.nid = next(_IDS)
        self.token = wire.Token(
            config.domain, self.zid, self.nid, self.nid, "NN", config.enclave, config.namespace, config.name
        )
        self._liveliness = self.declare_token(self.token)
        self.endpoints: list = []
        self._graph: zenoh.Subscriber | None = None
        self.conflicts: set[tuple[str, str]] = set()
        self._remote: dict[str, wire.Token] = {}
        self._on_conflict = None
        self._lock = threading.Lock()

    def declare_token(self, token: wire.Token):
        """rmw_zenoh's graph only; zenoh-bridge-ros2dds discovers the DDS side on its own."""
        if self.config.scheme != "rmw_zenoh":
            return None
        return self.session.liveliness().declare_token(token.key())

    def entity_token(self, kind: str, topic: str, typename: str, type_hash: str, qos: wire.QoS):
        c = self.config
        return wire.Token(
            c.domain,
            self.zid,
            self.nid,
            next(_IDS),
            kind,
            c.enclave,
            c.namespace,
            c.name,
            topic,
            wire.dds_type(typename),
            type_hash,
            qos.encode(),
        )

    def topic(self, name: str, remap: dict[str, str] | None = None) -> str:
        return wire.resolve_topic(name, self.config.namespace, remap)

    def publisher(self, topic: str, typename: str, qos: wire.QoS) -> RosPublisher:
        return self._added(RosPublisher(self, topic, typename, qos))

    def subscriber(self, topic: str, typename: str, qos: wire.QoS, handler):
        """A Zenoh subscriber on the topic's data key and its ``MS`` token; ``handler`` gets
        each Sample (a callable or a zenoh channel)."""
        c = self.config
        type_hash = wire.hash_field(c.distro, rosmsg.type_hash(typename, distro=c.distro))
        key = wire.data_key(c.scheme, c.domain, topic, typename, type_hash)
        token = self.entity_token("MS", topic, typename, type_hash, qos)
        sub = self.session.declare_subscriber(key, handler)
        self._added(_Subscription(sub, self.declare_token(token), token))
        return sub

    def watch_type_hashes(self, on_conflict) -> None:
        """Call ``on_conflict(ours, remote)`` (Tokens) once for each remote endpoint on one of our
        topics whose type hash differs (a different message version, or a different distro),
        whether it appeared before or after our endpoint."""
        self._on_conflict = on_conflict

        def on_token(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            if sample.kind != zenoh.SampleKind.PUT:
                self._remote.pop(key, None)
                return
            try:
                remote = wire.Token.parse(key)
            except ValueError:
                return
            if remote.zid != self.zid and remote.kind in ("MP", "MS"):
                self._remote[key] = remote
                for endpoint in list(self.endpoints):
                    self._check(endpoint.token, remote)

        self._graph = self.session.liveliness().declare_subscriber(
            f"{wire.LIVELINESS_ROOT}/{self.config.domain}/**", on_token, history=True
        )

    def _check(self, ours: wire.Token, remote: wire.Token) -> None:
        if self._on_conflict is None or not wire.type_hash_conflict(ours, remote):
            return
        with self._lock:
            seen = (ours.key(), remote.key())
            if seen in self.conflicts:
                return
            self.conflicts.add(seen)
        self._on_conflict(ours, remote)

    def _added(self, endpoint):
        self.endpoints.append(endpoint)
        for remote in list(self._remote.values()):
            self._check(endpoint.token, remote)
        return endpoint

    def close(self) -> None:
        if self._graph is not None:
            self._graph.undeclare()
            self._graph = None
        for endpoint in reversed(self.endpoints):
            endpoint.close()
        self.endpoints.clear()
        if self._liveliness is not None:
            self._liveliness.undeclare()
            self._liveliness = None


@dataclass
class _Subscription:
    sub: zenoh.Subscriber
    liveliness: zenoh.LivelinessToken | None
    token: wire.Token

    def close(self) -> None:
        self.sub.undeclare()
        if self.liveliness is not None:
            self.liveliness.undeclare()
