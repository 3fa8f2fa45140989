"""One count across cameras: tracks of several cameras that are one object. Pure, no I/O.

Cameras that share a base frame report track positions in it. Two tracks of different cameras
are one object when their labels match and their positions, observed within ``max_dt_s`` of each
other, are within ``tolerance_m``. An object has at most one live track per camera, and belongs
to (is counted for) the camera that saw it first, so summing the per-camera counts counts it
once. A track without a position is an object of its own: a pipeline without depth keeps its
per-camera behaviour. Objects that were counted apart (their depth came late) are merged into
the older one once they agree; what was counted is then counted once.

Events are rewritten so that each object id has one ``new`` and one ``end``: a second camera's
``new`` and every ``end`` but the last become ``update``s, and every event names the object
and all the cameras that have seen it. Two objects that were both announced and then merge
keep one id from then on (the older one's); the other id still owes its ``end``, and takes
the next ``end`` of any of the merged object's tracks but the last. An object of several
tracks has at least as many track ends as ids it absorbed, plus one, so every id ends.
"""

from __future__ import annotations

import bisect
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal, cast

import numpy as np

__all__ = ["CameraFusion", "FusedEvent"]

EventKind = Literal["new", "update", "end"]  # as shared.messages.EventKind


HISTORY_NS = 60_000_000_000
"""How long a track's positions are kept: another camera's stream (lossless, a slow replica)
may reach the tracker seconds behind this one's, and is compared at its own stamps."""


@dataclass
class _Member:
    """One camera's track of an object: where it was seen, and when (oldest first)."""

    stamps: list[int] = field(default_factory=list)
    positions: list[list[float]] = field(default_factory=list)
    velocity: list[float] | None = None  # m/s, to move a position to a stamp between frames

    def observe(self, stamp_ns: int, position: list[float] | None, velocity: list[float] | None) -> None:
        if position is not None and (not self.stamps or stamp_ns > self.stamps[-1]):
            self.stamps.append(stamp_ns)
            self.positions.append(position)
            if len(self.stamps) > 32 and self.stamps[0] < stamp_ns - 2 * HISTORY_NS:  # trim now and then
                cut = bisect.bisect_left(self.stamps, stamp_ns - HISTORY_NS)
                del self.stamps[:cut], self.positions[:cut]
        if velocity is not None:
            self.velocity = velocity

    def at(self, stamp_ns: int, max_dt_ns: int) -> np.ndarray | None:
        """Its position at ``stamp_ns``: the nearest one seen, moved on by its velocity; None if
        none was seen within ``max_dt_ns`` of it."""
        i = bisect.bisect_left(self.stamps, stamp_ns)
        near = [j for j in (i - 1, i) if 0 <= j < len(self.stamps)]
        if not near:
            return None
        j = min(near, key=lambda k: abs(self.stamps[k] - stamp_ns))
        dt_ns = stamp_ns - self.stamps[j]
        if abs(dt_ns) > max_dt_ns:
            return None
        if self.velocity is None:
            return np.array(self.positions[j])
        return np.add(self.positions[j], np.multiply(self.velocity, dt_ns / 1e9))


@dataclass
class _Object:
    object_id: int
    class_id: int
    owner: str
    members: dict[tuple[str, int], _Member] = field(default_factory=dict)
    cameras: list[str] = field(default_factory=list)
    announced: bool = False  # its 'new' went out
    counted: bool = False  # counted in unique_counts since the last reset()
    first_key: tuple[str, int] | None = None
    """The track that made the object (the first seen, in media order): its ``new`` is the
    object's, whichever track's ``new`` is published first (events wait for thumbnails)."""
    joined: tuple[tuple[str, int], ...] = ()
    """(camera, stamp) at which each camera first saw it: an event names the cameras that had
    seen the object by its own stamp, not by when it was published."""
    owed_ends: tuple[tuple[int, tuple[str, ...]], ...] = ()
    """Announced ids merged into this object, with their cameras: each still owes an ``end``
    (a tuple, replaced: an object restored from an older checkpoint has the class's empty one)."""


@dataclass(frozen=True)
class FusedEvent:
    """An object of several cameras appearing, updated or ending."""

    kind: EventKind
    object_id: int
    cameras: tuple[str, ...]  # every camera that saw the object, first one first


class CameraFusion:
    """Tracks of the cameras in one base frame that are one object (same label, within
    ``tolerance_m`` at the same time), so that each object counts once."""

    def __init__(self, tolerance_m: float = 0.5, max_dt_s: float = 1.0):
        if tolerance_m < 0 or max_dt_s < 0:
            raise ValueError("tolerance_m and max_dt_s must be >= 0")
        self.tolerance_m = tolerance_m
        self.max_dt_ns = int(max_dt_s * 1e9)
        self._objects: dict[int, _Object] = {}
        self._of_track: dict[tuple[str, int], int] = {}
        self._next_id = 0
        self._ended: Counter[tuple[str, int]] = Counter()
        self.active = False
        """True once any track had a position: only then do counts differ from per-camera ones."""
        self.merges = 0

    def observe(
        self,
        camera_id: str,
        stamp_ns: int,
        track_ids,
        class_ids,
        positions: np.ndarray | None = None,
        velocities: np.ndarray | None = None,
    ) -> list[int]:
        """Object ids of one camera's confirmed tracks at ``stamp_ns``; ``positions`` (N, 3) in the
        shared base frame, NaN rows (or None) where a track has no position; ``velocities``
        (N, 3, m/s, NaN where unknown) move another camera's last position to this stamp, since
        cameras' streams reach the tracker a little apart in time."""
        n = len(track_ids)
        if positions is None:
            positions = np.full((n, 3), np.nan)
        positions = np.asarray(positions, np.float64).reshape(n, 3)
        finite = cast(list[bool], np.isfinite(positions).all(axis=1).tolist())
        if velocities is None:
            velocities = np.full((n, 3), np.nan)
        velocities = np.asarray(velocities, np.float64).reshape(n, 3)
        moving = cast(list[bool], np.isfinite(velocities).all(axis=1).tolist())
        self.active |= any(finite)
        candidates = self._candidates(camera_id, int(stamp_ns)) if any(finite) else None
        out = []
        for tid, cls, pos, has_pos, vel, has_vel in zip(
            np.asarray(track_ids).tolist(),
            np.asarray(class_ids).tolist(),
            positions.tolist(),
            finite,
            velocities.tolist(),
            moving,
        ):
            key = (camera_id, int(tid))
            oid = self._of_track.get(key)
            if oid is None:
                match = self._match(candidates, int(cls), pos, exclude=None) if has_pos else None
                obj = match or self._new_object(key, int(cls))
                self._join(obj, key, _Member())
                if camera_id not in dict(obj.joined):
                    obj.joined += ((camera_id, int(stamp_ns)),)
            else:
                obj = self._objects[oid]
            obj.members[key].observe(int(stamp_ns), pos if has_pos else None, vel if has_vel else None)
            if oid is not None:
                obj.class_id = int(cls) if len(obj.members) == 1 else obj.class_id
                if has_pos and len(obj.cameras) == 1:
                    other = self._match(candidates, obj.class_id, pos, exclude=obj.object_id)
                    if other is not None:
                        obj = self._merge(obj, other)
                        candidates = self._candidates(camera_id, int(stamp_ns))
            obj.counted = True  # confirmed tracks only reach us: seen, so counted
            out.append(obj.object_id)
        return out

    def event(self, camera_id: str, track_id: int, kind: str, stamp_ns: int | None = None) -> FusedEvent | None:
        """The object-level event for a track event of ``camera_id`` at media time ``stamp_ns``
        (None: now); None for an unknown track. What it says depends on the observations up to
        its stamp only, not on when it is published: the same in every layout."""
        key = (camera_id, int(track_id))
        oid = self._of_track.get(key)
        if oid is None:
            return None
        obj = self._objects[oid]
        if kind == "end":
            return self._end(obj, key, stamp_ns)
        first = obj.first_key is None or obj.first_key == key  # None: restored from an older checkpoint
        fused: EventKind = "new" if kind == "new" and first and not obj.announced else "update"
        obj.announced |= fused == "new"
        return FusedEvent(fused, oid, _cameras_at(obj, stamp_ns))

    def _end(self, obj: _Object, key: tuple[str, int], stamp_ns: int | None) -> FusedEvent:
        """A track of ``obj`` ended: the object's ``end`` if it was the last, else an absorbed
        id's owed ``end``, else an ``update``."""
        obj.members.pop(key, None)
        del self._of_track[key]
        if not obj.members:
            del self._objects[obj.object_id]
            if obj.counted:
                self._ended[(obj.owner, obj.class_id)] += 1
            return FusedEvent("end", obj.object_id, _cameras_at(obj, stamp_ns))
        if obj.owed_ends:
            (gone_id, cameras), obj.owed_ends = obj.owed_ends[0], obj.owed_ends[1:]
            return FusedEvent("end", gone_id, cameras)
        return FusedEvent("update", obj.object_id, _cameras_at(obj, stamp_ns))

    def unique_counts(self) -> dict[tuple[str, int], int]:
        """Objects per (owning camera, class id) since start or the last reset()."""
        live = Counter((o.owner, o.class_id) for o in self._objects.values() if o.counted)
        return dict(self._ended + live)

    def reset(self) -> None:
        """Restart the counts; objects still in view count again when next seen."""
        self._ended.clear()
        for obj in self._objects.values():
            obj.counted = False

    def __len__(self) -> int:
        return len(self._objects)

    # -- inside --------------------------------------------------------------------------------
    def _new_object(self, key: tuple[str, int], class_id: int) -> _Object:
        obj = self._objects[self._next_id] = _Object(self._next_id, class_id, key[0], first_key=key)
        self._next_id += 1
        return obj

    def _join(self, obj: _Object, key: tuple[str, int], member: _Member) -> None:
        obj.members[key] = member
        self._of_track[key] = obj.object_id
        if key[0] not in obj.cameras:
            obj.cameras.append(key[0])

    def _candidates(self, camera_id: str, stamp_ns: int):
        """What a track of ``camera_id`` may join: other cameras' members seen within max_dt of
        ``stamp_ns``, of objects with no live track on this camera, as arrays; None if none."""
        objs, classes, points = [], [], []
        for obj in self._objects.values():
            if any(c == camera_id for c, _ in obj.members):
                continue
            for other in obj.members.values():
                point = other.at(stamp_ns, self.max_dt_ns)
                if point is not None:
                    objs.append(obj)
                    classes.append(obj.class_id)
                    points.append(point)
        return (objs, np.array(classes), np.array(points)) if objs else None

    def _match(self, candidates, class_id: int, position: np.ndarray, exclude: int | None) -> _Object | None:
        """The nearest candidate of the class within the tolerance of ``position``."""
        if candidates is None:
            return None
        objs, classes, points = candidates
        d = np.linalg.norm(points - position, axis=1)
        d[(classes != class_id) | (d > self.tolerance_m)] = np.inf
        for i in np.argsort(d).tolist():
            if not np.isfinite(d[i]):
                return None
            if objs[i].object_id != exclude and objs[i].object_id in self._objects:
                return objs[i]
        return None

    def _merge(self, a: _Object, b: _Object) -> _Object:
        """One object from two that turned out to be the same. The announced one lives on (its
        ``new`` named its id), the older of two; an announced id merged away owes its ``end``."""
        keep, gone = (a, b) if (not a.announced, a.object_id) < (not b.announced, b.object_id) else (b, a)
        owed = ((gone.object_id, tuple(gone.cameras)),) if gone.announced else ()
        keep.owed_ends = keep.owed_ends + owed + gone.owed_ends
        for key, member in gone.members.items():
            self._join(keep, key, member)
        for cam in gone.cameras:
            if cam not in keep.cameras:
                keep.cameras.append(cam)
        joined = dict(keep.joined)
        for cam, stamp in gone.joined:
            joined[cam] = min(stamp, joined.get(cam, stamp))
        keep.joined = tuple(joined.items())
        keep.announced |= gone.announced
        keep.counted |= gone.counted
        del self._objects[gone.object_id]
        self.merges += 1
        return keep


def _cameras_at(obj: _Object, stamp_ns: int | None) -> tuple[str, ...]:
    """The cameras that had seen ``obj`` by ``stamp_ns`` (all of them for None), first one first."""
    if stamp_ns is None:
        return tuple(obj.cameras)
    joined = dict(obj.joined)
    return tuple(c for c in obj.cameras if joined.get(c, stamp_ns) <= stamp_ns)
