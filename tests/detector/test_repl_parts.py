"""Live replicas on their own keys, each side alone, in process, without Zenoh: the camera's
``LiveRouter`` (which keys a frame goes on) and the detector's ``LiveIntake`` and
``SharedFrameKey`` (which frames it takes, and when it leaves the shared key)."""

from __future__ import annotations

import dataclasses
from typing import Any

from services.camera.live_replicas import LiveRouter
from services.detector.replicas import LiveIntake, ReplicaSplit, SharedFrameKey
from shared import messages as m
from shared.handlers import LatestPerKey, ReplicaSet
from tests.detector.fakes import FakeSample, FakeService, frame, frame_sample, token_sample


class Pub:
    """A publisher that keeps what it is given; ``matching`` as Zenoh's matching status says."""

    def __init__(self, key: str, matching: bool = False):
        self.key = key
        self.matching = matching
        self.puts: list[bytes] = []
        self.undeclared = False

    def put(self, payload: bytes, *, attachment: bytes | None = None) -> None:
        self.puts.append(payload)

    def undeclare(self) -> None:
        self.undeclared = True

    @property
    def matching_status(self) -> Any:
        return dataclasses.make_dataclass("MatchingStatus", [("matching", bool)])(self.matching)


def _router(*replicas: str, heard: bool = True) -> tuple[LiveRouter, Pub, dict[str, Pub], FakeService]:
    svc = FakeService("cam0")
    shared = Pub("vm/cam0/frame")
    opened: dict[str, Pub] = {}

    def open_key(replica: str) -> Pub:
        opened[replica] = Pub(f"vm/cam0/frame/{replica}")
        return opened[replica]

    router = LiveRouter(svc, ReplicaSet(), shared, open_key, lambda i, answer: answer() if heard else None)
    for replica in replicas:
        router.on_token(token_sample("detector", replica))
    return router, shared, opened, svc


def _keys(pubs) -> list[str]:
    return [p.key for p in pubs]


# -- the camera's side ---------------------------------------------------------------------------
def test_no_replica_or_one_the_frame_goes_on_the_shared_key_as_before():
    router, shared, opened, _ = _router()
    assert router.targets(0) == [shared]
    router.on_token(token_sample("detector", "det-a"))
    assert [router.targets(seq) for seq in range(3)] == [[shared]] * 3 and not opened


def test_two_replicas_each_frame_to_its_owner_alone_by_the_replica_set_rule():
    router, shared, opened, svc = _router("det-b", "det-a")
    # The detectors' own rule decides, so both sides agree: seq % 2 over the names, sorted.
    det_a, det_b = ReplicaSet("det-a"), ReplicaSet("det-b")
    for mine, other in ((det_a, "det-b"), (det_b, "det-a")):
        mine.on_token(other, True, 0.0)
        mine.on_heartbeat(other, 0.0)
    for seq in range(6):
        (pub,) = router.targets(seq)  # nobody else subscribes: not on the shared key
        owner = "det-a" if det_a.owns(seq, 0.0) else "det-b"
        assert det_b.owns(seq, 0.0) == (owner == "det-b")
        assert pub.key == f"vm/cam0/frame/{owner}"
    assert set(opened) == {"det-a", "det-b"}
    assert svc.counters["frames_to_replica_keys"] == 6 and svc.counters["frames_on_frame_key"] == 0
    assert svc.gauges["live_replicas"] == 2


def test_the_shared_key_too_while_somebody_else_subscribes_there():
    router, shared, _, svc = _router("det-a", "det-b")
    shared.matching = True  # the monitor's view, the recorder, the motion stage ...
    assert _keys(router.targets(0)) == ["vm/cam0/frame/det-a", "vm/cam0/frame"]
    shared.matching = False
    assert _keys(router.targets(1)) == ["vm/cam0/frame/det-b"]
    assert svc.counters["frames_on_frame_key"] == 1


def test_a_token_without_heartbeats_takes_no_share():
    router, shared, opened, _ = _router("det-a", "det-b", heard=False)
    assert router.targets(0) == [shared] and not opened  # neither is a member yet
    router.on_status(FakeSample("vm/svc/detector/det-a/status"))
    router.on_status(FakeSample("vm/svc/camera/det-b/status"))  # not a detector: no heartbeat
    assert router.targets(1) == [shared]
    router.on_status(FakeSample("vm/svc/detector/det-b/status"))
    assert _keys(router.targets(1)) == ["vm/cam0/frame/det-b"]


def test_a_replica_that_leaves_loses_its_share_and_its_publisher():
    router, shared, opened, _ = _router("det-a", "det-b", "det-c")
    assert _keys(router.targets(2)) == ["vm/cam0/frame/det-c"]
    router.on_token(token_sample("detector", "det-c", alive=False))
    assert _keys(router.targets(2)) == ["vm/cam0/frame/det-a"]  # rebalanced at the next frame
    assert opened["det-c"].undeclared
    router.on_token(token_sample("detector", "det-b", alive=False))
    assert router.targets(3) == [shared]  # one left: as before
    router.close()
    assert opened["det-a"].undeclared


def test_non_detector_tokens_and_foreign_keys_are_ignored():
    router, shared, opened, _ = _router("det-a")
    router.on_token(token_sample("tracker", "trk"))
    router.on_token(FakeSample("elsewhere/svc/detector/x"))
    assert router.targets(0) == [shared] and not opened


# -- the detector's side ---------------------------------------------------------------------------
def _split(svc, *others: str) -> ReplicaSplit:
    split = ReplicaSplit(svc, ReplicaSet(svc.instance), lambda instance, answer: answer())
    for other in others:
        split.on_token(token_sample("detector", other))
    return split


def _assigned(f: m.Frame, to: str) -> Any:
    sample = frame_sample(f)
    sample.key_expr = f"vm/{f.camera_id}/frame/{to}"
    return sample


def test_a_frame_on_our_own_key_is_ours_whatever_our_split_says():
    svc = FakeService("det-a")
    intake = LiveIntake(svc, LatestPerKey(), _split(svc, "det-b"), lambda cam: True)
    intake.offer(_assigned(frame(1), "det-a"))  # det-b's by our split: the camera decided otherwise
    got = intake.take(0.01)
    assert got is not None and got.seq == 1 and svc.counters["frames_for_other_replicas"] == 0


def test_a_routing_cameras_frames_on_the_shared_key_are_not_taken_twice():
    svc = FakeService("det-a")
    latest = LatestPerKey()
    intake = LiveIntake(svc, latest, _split(svc, "det-b"), lambda cam: True)
    intake.offer(_assigned(frame(2), "det-a"))
    intake.offer(frame_sample(frame(2)))  # the same frame, for the monitor
    intake.offer(frame_sample(frame(4, camera_id="cam1")))  # a camera that routes nothing
    assert latest.pending() == 2 and svc.counters["frames_for_other_consumers"] == 1
    assert sorted(f.seq for f in (intake.take(0.01), intake.take(0.01)) if f is not None) == [2, 4]


def test_dropped_frames_of_ours_are_counted_in_strides_on_our_own_key():
    svc = FakeService("det-a")
    intake = LiveIntake(svc, LatestPerKey(), _split(svc, "det-b"), lambda cam: True)
    for seq in (0, 6):  # 2 and 4, ours, never came
        intake.offer(_assigned(frame(seq), "det-a"))
        assert intake.take(0.01) is not None
    assert svc.counters["frames_dropped"] == 2


class Subscriptions:
    def __init__(self):
        self.declared = 0
        self.live: list[Pub] = []

    def declare(self) -> Any:
        self.declared += 1
        self.live.append(Pub("vm/*/frame"))
        return self.live[-1]


def test_the_shared_key_is_held_only_while_the_replica_is_alone():
    svc = FakeService("det-a")
    split, subs = _split(svc), Subscriptions()
    shared = SharedFrameKey(split, subs.declare)
    shared.update()
    assert shared.held and subs.declared == 1  # alone: as before
    split.on_token(token_sample("detector", "det-b"))
    shared.update()
    assert not shared.held and subs.live[0].undeclared
    split.on_token(token_sample("detector", "det-b", alive=False))
    shared.update()
    assert shared.held and subs.declared == 2
    shared.close()
    assert subs.live[1].undeclared and not shared.held
