"""The camera's live flow with detector replicas: each frame once, on its owner's key.

With two or more live detector replicas, the camera sends each frame only to the replica whose
share its seq is, on that replica's own key ``<prefix>/<camera>/frame/<replica>`` (as lossless
does), so K replicas on K hosts pull the stream once between them, not K times. The replicas are
found as each replica finds them (shared.handlers.ReplicaSet: a liveliness token *and* Status
heartbeats, ranked by name, ``seq % N``), so both sides agree on who owns which seq.

``<prefix>/<camera>/frame`` carries the frame as well only while someone subscribes there (the
monitor's view, the recorder, Foxglove, the ROS 2 bridge, the motion stage, a tool): Zenoh's
publisher matching status says so. The replicas leave that key while they are two or more
(services/detector/replicas.py), so what matches it is somebody else.

With one replica or none nothing changes: the frame goes on ``<prefix>/<camera>/frame`` alone,
where that replica takes it, together with frames of publishers that route nothing (a replay,
a test, a tool).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

import zenoh

from shared import messages as m
from shared.handlers import BoundedMap, ReplicaSet
from shared.keys import Keys

MAX_REPLICAS = 64
"""Publishers kept for replica keys: the least recently used beyond this is undeclared."""


class Putter(Protocol):
    """What the router hands out: a Zenoh publisher (a stand-in in tests)."""

    def put(self, payload: bytes, *, attachment: bytes | None = None) -> None: ...

    def undeclare(self) -> None: ...


class SharedKey(Protocol):
    """The publisher on ``<prefix>/<camera>/frame``: it knows whether anybody subscribes."""

    def put(self, payload: bytes, *, attachment: bytes | None = None) -> None: ...

    @property
    def matching_status(self) -> object: ...


def subscribed(key: SharedKey) -> bool:
    """Does anybody subscribe to the shared key? zenoh-python 1.10 returns a MatchingStatus
    (its ``matching``), which its stubs call a bool: either is read right."""
    status = key.matching_status
    return bool(getattr(status, "matching", status))


class ServiceFacts(Protocol):
    """What the router uses of shared.service.Service."""

    keys: Keys
    counters: dict[str, int]
    gauges: dict[str, float]


class LiveRouter:
    """Which keys a live frame goes on, from the live replicas and who else subscribes."""

    def __init__(
        self,
        svc: ServiceFacts,
        members: ReplicaSet,
        shared_key: SharedKey,
        open_replica_key: Callable[[str], Putter],
        ask_status: Callable[[str, Callable[[], None]], None],
    ):
        """``members``: a ReplicaSet that is no replica itself (``me=""``); ``shared_key``: the
        publisher on ``<prefix>/<camera>/frame``; ``open_replica_key(replica)``: a live-flow
        publisher on that replica's key; ``ask_status(replica, on_answer)``: query its Status
        (the shell does it with a Zenoh get)."""
        self.svc = svc
        self.members = members
        self.shared_key = shared_key
        self._open = open_replica_key
        self._ask_status = ask_status
        self._pubs: BoundedMap[str, Putter] = BoundedMap(MAX_REPLICAS, on_evict=self._evicted)
        self.subscriptions: list[zenoh.Subscriber] = []
        """Set by ``open_live_router``: undeclared by ``close``."""

    def _evicted(self, _replica: str, pub: Putter) -> None:
        pub.undeclare()

    # -- liveliness and heartbeats of the detectors (Zenoh callbacks) ---------------------------
    def on_token(self, sample: zenoh.Sample) -> None:
        instance = self._detector(sample)
        if instance is None:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        self.members.on_token(instance, alive, time.monotonic())
        if alive:  # its Status now, not at its next heartbeat: the split starts at once
            self._ask_status(instance, lambda: self.members.on_heartbeat(instance, time.monotonic()))

    def on_status(self, sample: zenoh.Sample) -> None:
        instance = self._detector(sample)
        if instance is not None:
            self.members.on_heartbeat(instance, time.monotonic())

    def _detector(self, sample: zenoh.Sample) -> str | None:
        try:
            service, instance = self.svc.keys.parse_service(str(sample.key_expr))
        except ValueError:
            return None
        return instance if service == "detector" else None

    # -- the frame's keys (the publishing thread) ---------------------------------------------
    def targets(self, seq: int) -> list[Putter | SharedKey]:
        """The publishers frame ``seq`` goes on: its owner's key and, while anybody subscribes
        there, the shared key; with fewer than two replicas the shared key alone."""
        members = self.members.members(time.monotonic())
        self.svc.gauges["live_replicas"] = len(members)
        self._close_gone(members)
        if len(members) < 2:
            self.svc.counters["frames_on_frame_key"] += 1
            return [self.shared_key]
        owner = members[seq % len(members)]
        pub = self._pubs.get(owner)
        if pub is None:
            pub = self._pubs[owner] = self._open(owner)
        self.svc.counters["frames_to_replica_keys"] += 1
        if not subscribed(self.shared_key):
            return [pub]
        self.svc.counters["frames_on_frame_key"] += 1
        return [pub, self.shared_key]

    def _close_gone(self, members: list[str]) -> None:
        for gone in [r for r in self._pubs if r not in members]:
            pub = self._pubs.pop(gone)
            if pub is not None:
                pub.undeclare()

    def close(self) -> None:
        for sub in self.subscriptions:
            sub.undeclare()
        for replica in list(self._pubs):
            pub = self._pubs.pop(replica)
            if pub is not None:
                pub.undeclare()


def open_live_router(session: zenoh.Session, svc, camera_id: str, shared_key: zenoh.Publisher) -> LiveRouter:
    """The router wired to Zenoh: detector tokens (with their history) and heartbeats in, a
    live-flow publisher (express, dropping when congested) per replica key out."""
    keys: Keys = svc.keys

    def open_replica_key(replica: str) -> zenoh.Publisher:
        return svc.publisher(keys.assigned_frame(camera_id, replica), m.Frame)

    def ask_status(instance: str, on_answer: Callable[[], None]) -> None:
        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                on_answer()

        session.get(keys.stats("detector", instance), zenoh.handlers.Callback(on_reply), timeout=2.0)

    router = LiveRouter(svc, ReplicaSet(), shared_key, open_replica_key, ask_status)
    router.subscriptions = [
        session.liveliness().declare_subscriber(keys.liveliness("detector", "*"), router.on_token, history=True),
        session.declare_subscriber(keys.status("detector", "*"), router.on_status),
    ]
    return router
