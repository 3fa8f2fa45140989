"""Zone and line events from tracks: enter, exit, loiter and cross, and the counts behind them.

The engine is fed each camera's tracks frame by frame, in media-time order, and is a pure
function of that stream: the same tracks give the same events on every machine and layout.

Semantics (Frigate's and supervision's, with their known faults mended):

1. Where an object is: a box's anchor point (bottom-centre by default) for image shapes; for
   ground shapes its position in the shape's frame: ``position_m`` from depth, or the anchor
   through the camera's ground homography. A lost track (predicted box) is no evidence either
   way, so a track lost and re-found inside a zone neither exits nor enters again.
2. Zones, with inertia in seconds of media time: inside for ``inertia_s`` before ``enter``,
   outside for ``inertia_s`` before ``exit``; ``loiter`` once per stay after ``loiter_s``. A track
   that ends while inside exits at once.
3. Lines count a crossing only where the path meets the segment itself (never its invisible
   extension), once per track and direction, and a side counts only ``hysteresis`` past the
   line, so jitter on it never counts twice.
4. Across cameras a fused object (``object_id`` ≥ 0) is one object in a ground zone: its first
   observer's sightings decide, the next takes over when that track ends.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TypeVar

from services.zones.shapes import (
    XY,
    anchor_point,
    apply_homography,
    crosses_segment,
    inside_circle,
    inside_polygon,
)
from services.zones.spec import IMAGE, LineSpec, ZoneSettings, ZoneSpec

T = TypeVar("T")
SPEED_SMOOTHING = 0.5
"""Weight of the newest step in the ground speed (an exponential average over sightings)."""


@dataclass(frozen=True)
class Sighting:
    """What the engine needs of one track in one frame (``shared.messages.Track``)."""

    track_id: int
    label: str
    box: tuple[float, float, float, float]
    lost: bool = False
    object_id: int = -1
    position: tuple[float, float, float] | None = None
    position_frame: str = ""


@dataclass(frozen=True)
class ZoneEvent:
    kind: str
    """'enter', 'exit', 'loiter' or 'cross'."""
    name: str
    camera_id: str
    track_id: int
    object_id: int
    label: str
    seq: int
    stamp_ns: int
    direction: str = ""
    """'in' or 'out' for a crossing: 'in' is from the left of start→end to its right."""
    dwell_s: float = 0.0
    speed_mps: float = -1.0
    """Ground speed where the object has a ground position (-1: unknown)."""


@dataclass(slots=True)
class _Stay:
    """One object's membership of one zone."""

    label: str
    observer: tuple[str, int]
    inside: bool = False
    differs_since: int | None = None
    entered_ns: int = 0
    ever_entered: bool = False
    loitered: bool = False


@dataclass(slots=True)
class _Side:
    """One object's side of one line."""

    observer: tuple[str, int]
    side: int = 0
    last: XY | None = None
    counted: set[str] = field(default_factory=set)


@dataclass(slots=True)
class _Frame:
    """The current frame's context, handed to each step."""

    camera_id: str
    seq: int
    stamp_ns: int
    events: list[ZoneEvent] = field(default_factory=list)


class _Zone:
    """A zone made ready for the hot path: its bounding box first, then the exact test."""

    __slots__ = ("spec", "name", "labels", "anchor", "inertia_ns", "loiter_ns", "bbox")

    def __init__(self, spec: ZoneSpec):
        self.spec, self.name, self.labels, self.anchor = spec, spec.name, frozenset(spec.labels), spec.anchor
        self.inertia_ns, self.loiter_ns = spec.inertia_s * 1e9, spec.loiter_s * 1e9
        if spec.circle:
            x, y, r = spec.circle
            self.bbox = (x - r, y - r, x + r, y + r)
        else:
            xs, ys = [p[0] for p in spec.polygon], [p[1] for p in spec.polygon]
            self.bbox = (min(xs), min(ys), max(xs), max(ys))

    def near(self, point: tuple) -> bool:
        """Inside the zone's bounding box (the cheap test that rules most objects out)."""
        x1, y1, x2, y2 = self.bbox
        return x1 <= point[0] <= x2 and y1 <= point[1] <= y2

    def contains(self, point: tuple) -> bool:
        x, y = point[0], point[1]
        x1, y1, x2, y2 = self.bbox
        if not (x1 <= x <= x2 and y1 <= y <= y2):
            return False
        zone = self.spec
        inside = inside_circle((x, y), zone.circle) if zone.circle else inside_polygon((x, y), zone.polygon)
        if inside and zone.z_range and len(point) > 2:
            inside = zone.z_range[0] <= point[2] <= zone.z_range[1]
        return inside


class _Line:
    """A line made ready for the hot path: its direction and length computed once."""

    __slots__ = ("spec", "name", "labels", "anchor", "frame", "camera", "a", "b", "dx", "dy", "length", "hysteresis")

    def __init__(self, spec: LineSpec):
        self.spec, self.name, self.labels = spec, spec.name, frozenset(spec.labels)
        self.anchor, self.frame, self.camera, self.hysteresis = spec.anchor, spec.frame, spec.camera, spec.hysteresis
        self.a, self.b = (spec.start[0], spec.start[1]), (spec.end[0], spec.end[1])
        self.dx, self.dy = self.b[0] - self.a[0], self.b[1] - self.a[1]
        self.length = math.hypot(self.dx, self.dy)

    def distance(self, p: XY) -> float:
        """``shapes.signed_distance`` with the line's own constants."""
        return (self.dx * (p[1] - self.a[1]) - self.dy * (p[0] - self.a[0])) / self.length


class ZoneEngine:
    """Events and counts for the zones and lines of ``settings``."""

    def __init__(self, settings: ZoneSettings, ground: dict[str, tuple[str, tuple[float, ...]]] | None = None):
        self.zones = [_Zone(z) for z in settings.zones]
        self.lines = [_Line(ln) for ln in settings.lines]
        self.ground = dict(ground or {})
        """camera → (frame, image→ground homography) for cameras without depth."""
        self.image_zones = _by(self.zones, lambda z: z.spec.frame == IMAGE, lambda z: z.spec.camera)
        self.ground_zones = _by(self.zones, lambda z: z.spec.frame != IMAGE, lambda z: z.spec.frame)
        self.image_lines = _by(self.lines, lambda ln: ln.frame == IMAGE, lambda ln: ln.camera)
        self.ground_lines = _by(self.lines, lambda ln: ln.frame != IMAGE, lambda ln: ln.frame)
        self.stays: dict[tuple[str, tuple], _Stay] = {}
        self.sides: dict[tuple[str, tuple], _Side] = {}
        self.present: dict[str, set[int]] = {}
        self.speeds: dict[tuple, tuple[float, float, int, float]] = {}
        self.object_of: dict[tuple[str, int], int] = {}
        """(camera, track) → the fused object it is part of, for the tracks that have one."""
        self.staying: dict[tuple, set[str]] = {}
        """Object key → the zones that remember it (the others need no look-up but a box test)."""
        self.entered: Counter[tuple[str, str]] = Counter()
        self.crossed: Counter[tuple[str, str, str]] = Counter()

    # 1. one frame of one camera -----------------------------------------------------------------
    def update(self, camera_id: str, seq: int, stamp_ns: int, sightings: Sequence[Sighting]) -> list[ZoneEvent]:
        frame = _Frame(camera_id, seq, stamp_ns)
        for s in sightings:
            if not s.lost:
                self._observe(frame, s)
        now = {s.track_id for s in sightings}
        gone = self.present.get(camera_id, set()) - now
        self.present[camera_id] = now
        if gone:
            self._end_tracks(frame, gone)
        return frame.events

    def _observe(self, frame: _Frame, s: Sighting) -> None:
        camera = frame.camera_id
        track_key = ("t", camera, s.track_id)
        if s.object_id >= 0:
            self.object_of[(camera, s.track_id)] = s.object_id
        object_key = ("o", s.object_id) if s.object_id >= 0 else track_key
        ground = self._ground_point(camera, s)
        speed = -1.0 if ground is None else self._speed(object_key, ground[1], frame.stamp_ns)
        anchors: dict[str, XY] = {}  # most shapes share one anchor: compute it once per track
        staying = self.staying.get(track_key, ())
        for zone in self.image_zones.get(camera, ()):
            if not zone.labels or s.label in zone.labels:
                point = anchors.get(zone.anchor) or anchors.setdefault(zone.anchor, anchor_point(s.box, zone.anchor))
                if zone.name in staying or zone.near(point):  # the rest: never inside, and not now
                    self._zone_step(frame, zone, s, track_key, point, speed)
        for line in self.image_lines.get(camera, ()):
            if not line.labels or s.label in line.labels:
                point = anchors.get(line.anchor) or anchors.setdefault(line.anchor, anchor_point(s.box, line.anchor))
                # The distance first: a point in the line's dead band changes nothing (no state read).
                distance = line.distance(point)
                if distance >= line.hysteresis or -distance >= line.hysteresis:
                    self._line_step(frame, line, s, track_key, point, speed, distance)
        if ground is None:
            return
        staying = self.staying.get(object_key, ())
        for zone in self.ground_zones.get(ground[0], ()):
            if (not zone.labels or s.label in zone.labels) and (zone.name in staying or zone.near(ground[1])):
                self._zone_step(frame, zone, s, object_key, ground[1], speed)
        for line in self.ground_lines.get(ground[0], ()):
            if not line.labels or s.label in line.labels:
                point = ground[1][:2]
                distance = line.distance(point)
                if distance >= line.hysteresis or -distance >= line.hysteresis:
                    self._line_step(frame, line, s, object_key, point, speed, distance)

    # 2. zones -----------------------------------------------------------------------------------
    def _zone_step(self, frame: _Frame, zone: _Zone, s: Sighting, key: tuple, point: tuple, speed: float) -> None:
        me = (frame.camera_id, s.track_id)
        stay = self.stays.get((zone.name, key))
        if stay is not None and stay.observer != me:
            return  # another camera's track of the same fused object decides
        evidence = zone.contains(point)
        if stay is None:
            if not evidence:
                return  # never inside: nothing to remember
            stay = self.stays[(zone.name, key)] = _Stay(label=s.label, observer=me)
            self.staying.setdefault(key, set()).add(zone.name)
        if evidence == stay.inside:
            stay.differs_since = None
        else:
            if stay.differs_since is None:
                stay.differs_since = frame.stamp_ns
            if frame.stamp_ns - stay.differs_since >= zone.inertia_ns:
                self._flip(frame, zone, s, stay, speed)
        if stay.inside and zone.loiter_ns > 0 and not stay.loitered:
            if frame.stamp_ns - stay.entered_ns >= zone.loiter_ns:
                stay.loitered = True
                dwell = (frame.stamp_ns - stay.entered_ns) / 1e9
                frame.events.append(self._event(frame, "loiter", zone.name, s, speed, dwell))

    def _flip(self, frame: _Frame, zone: _Zone, s: Sighting, stay: _Stay, speed: float) -> None:
        changed_at = frame.stamp_ns if stay.differs_since is None else stay.differs_since
        if stay.inside:  # exit: it was inside from entered_ns until it was first seen outside
            stay.inside = False
            dwell = (changed_at - stay.entered_ns) / 1e9
        else:
            stay.inside, stay.entered_ns, stay.loitered, stay.ever_entered = True, changed_at, False, True
            stay.label = s.label
            self.entered[(zone.name, stay.label)] += 1
            dwell = (frame.stamp_ns - changed_at) / 1e9
        kind = "enter" if stay.inside else "exit"
        frame.events.append(self._event(frame, kind, zone.name, s, speed, dwell))
        stay.differs_since = None

    # 3. lines -----------------------------------------------------------------------------------
    def _line_step(
        self, frame: _Frame, line: _Line, s: Sighting, key: tuple, point: tuple, speed: float, distance: float
    ) -> None:
        """``point`` is ``distance`` from the line, past its dead band on one side."""
        me = (frame.camera_id, s.track_id)
        state = self.sides.get((line.name, key))
        if state is None:
            state = self.sides[(line.name, key)] = _Side(observer=me)
        elif state.observer != me:
            return
        if distance == 0:
            return  # a zero dead band: exactly on the line is no side
        point = (point[0], point[1])
        side = 1 if distance > 0 else -1
        if side == state.side:
            state.last = point  # the same side: only the last point moves on
            return
        if (
            state.side
            and side != state.side
            and state.last is not None
            and crosses_segment(state.last, point, line.a, line.b)
        ):
            direction = "in" if side > 0 else "out"
            if direction not in state.counted:
                state.counted.add(direction)
                self.crossed[(line.name, direction, s.label)] += 1
                event = self._event(frame, "cross", line.name, s, speed)
                frame.events.append(_with_direction(event, direction))
        state.side, state.last = side, point

    # 4. tracks that ended -------------------------------------------------------------------------
    def _end_tracks(self, frame: _Frame, gone: set[int]) -> None:
        ended = {(frame.camera_id, t) for t in gone}
        for key, stay in list(self.stays.items()):
            if stay.observer not in ended:
                continue
            heir = self._heir(key[1], ended)
            if heir is not None:
                stay.observer, stay.differs_since = heir, None
                continue
            if stay.inside:
                zone_name = key[0]
                frame.events.append(
                    ZoneEvent(
                        "exit",
                        zone_name,
                        frame.camera_id,
                        stay.observer[1],
                        _object_id(key[1]),
                        stay.label,
                        frame.seq,
                        frame.stamp_ns,
                        dwell_s=(frame.stamp_ns - stay.entered_ns) / 1e9,
                    )
                )
            del self.stays[key]
            self._left(key[1], key[0])
        for key, state in list(self.sides.items()):
            if state.observer in ended:
                heir = self._heir(key[1], ended)
                if heir is None:
                    del self.sides[key]
                else:
                    state.observer = heir
        for obj in [k for k in self.speeds if k[0] == "t" and (k[1], k[2]) in ended]:
            del self.speeds[obj]
        for track in ended:
            self.object_of.pop(track, None)

    def _left(self, key: tuple, zone: str) -> None:
        names = self.staying.get(key)
        if names is not None:
            names.discard(zone)
            if not names:
                del self.staying[key]

    def _heir(self, object_key: tuple, ended: set[tuple[str, int]]) -> tuple[str, int] | None:
        """For a fused object, another camera's live track of it (None for plain tracks)."""
        if object_key[0] != "o":
            return None
        for camera, tracks in self.present.items():
            for track in tracks:
                if (camera, track) not in ended and self.object_of.get((camera, track)) == object_key[1]:
                    return camera, track
        return None

    # counts ----------------------------------------------------------------------------------------
    def occupancy(self) -> Counter[tuple[str, str]]:
        """(zone, label) → objects inside now."""
        return Counter((key[0], stay.label) for key, stay in self.stays.items() if stay.inside)

    def zones_of(self, camera_id: str, track_id: int, object_id: int = -1) -> tuple[list[str], list[str]]:
        """(current zones, zones entered at least once) of one track, in the order declared."""
        current, entered = [], []
        for zone in self.zones:
            stay = self.stays.get((zone.name, _key(camera_id, track_id, object_id, zone.spec.frame)))
            if stay is not None and stay.inside:
                current.append(zone.name)
            if stay is not None and stay.ever_entered:
                entered.append(zone.name)
        return current, entered

    def status_counts(self) -> tuple[dict[str, int], dict[str, float]]:
        """Counters (entered, crossed in/out per label) and gauges (occupancy per label) for Status."""
        counters = {f"zone.{z}.entered.{label}": n for (z, label), n in sorted(self.entered.items())}
        counters.update({f"line.{ln}.{d}.{label}": n for (ln, d, label), n in sorted(self.crossed.items())})
        gauges = {f"zone.{z}.occupancy.{label}": float(n) for (z, label), n in sorted(self.occupancy().items())}
        return counters, gauges

    # checkpoints ---------------------------------------------------------------------------------
    def to_state(self) -> dict:
        """The engine's memory as builtins (a tracker checkpoint holds it; no pickle)."""
        return {
            "stays": [
                [name, list(key), st.label, list(st.observer), st.inside, st.differs_since, st.entered_ns,
                 st.ever_entered, st.loitered]
                for (name, key), st in self.stays.items()
            ],
            "sides": [
                [name, list(key), list(sd.observer), sd.side, list(sd.last) if sd.last else None, sorted(sd.counted)]
                for (name, key), sd in self.sides.items()
            ],
            "present": [[cam, sorted(tracks)] for cam, tracks in self.present.items()],
            "speeds": [[list(key), *value] for key, value in self.speeds.items()],
            "object_of": [[cam, track, obj] for (cam, track), obj in self.object_of.items()],
            "entered": [[z, label, n] for (z, label), n in self.entered.items()],
            "crossed": [[ln, d, label, n] for (ln, d, label), n in self.crossed.items()],
        }  # fmt: skip

    def restore(self, state: dict) -> None:
        """Carry on from ``to_state``'s output (of an engine with the same zones and lines)."""
        self.stays = {
            (name, tuple(key)): _Stay(label, (obs[0], obs[1]), inside, since, entered, ever, loitered)
            for name, key, label, obs, inside, since, entered, ever, loitered in state["stays"]
        }
        self.sides = {
            (name, tuple(key)): _Side((obs[0], obs[1]), side, tuple(last) if last else None, set(counted))
            for name, key, obs, side, last, counted in state["sides"]
        }
        self.staying = {}
        for name, key in self.stays:
            self.staying.setdefault(key, set()).add(name)
        self.present = {cam: set(tracks) for cam, tracks in state["present"]}
        self.speeds = {tuple(key): (x, y, stamp, speed) for key, x, y, stamp, speed in state["speeds"]}
        self.object_of = {(cam, track): obj for cam, track, obj in state["object_of"]}
        self.entered = Counter({(z, label): n for z, label, n in state["entered"]})
        self.crossed = Counter({(ln, d, label): n for ln, d, label, n in state["crossed"]})

    # helpers -----------------------------------------------------------------------------------------
    def _ground_point(self, camera_id: str, s: Sighting) -> tuple[str, tuple[float, float, float]] | None:
        if s.position is not None and s.position_frame:
            return s.position_frame, s.position
        plane = self.ground.get(camera_id)
        if plane is None:
            return None
        xy = apply_homography(plane[1], anchor_point(s.box, "bottom_center"))
        return None if xy is None else (plane[0], (xy[0], xy[1], 0.0))

    def _speed(self, key: tuple, position: tuple, stamp_ns: int) -> float:
        x, y = position[0], position[1]
        last = self.speeds.get(key)
        speed = -1.0
        if last is not None and stamp_ns > last[2]:
            step = math.hypot(x - last[0], y - last[1]) / ((stamp_ns - last[2]) / 1e9)
            speed = step if last[3] < 0 else SPEED_SMOOTHING * step + (1 - SPEED_SMOOTHING) * last[3]
        elif last is not None:
            speed = last[3]
        self.speeds[key] = (x, y, stamp_ns, speed)
        return speed

    def _event(self, frame: _Frame, kind: str, name: str, s: Sighting, speed: float, dwell: float = 0.0) -> ZoneEvent:
        return ZoneEvent(
            kind, name, frame.camera_id, s.track_id, s.object_id, s.label, frame.seq, frame.stamp_ns,
            dwell_s=dwell, speed_mps=round(speed, 3) if speed >= 0 else -1.0,
        )  # fmt: skip


def _key(camera_id: str, track_id: int, object_id: int, frame: str) -> tuple:
    """One object's key for a shape in ``frame``: a fused object is one object on the ground."""
    if object_id >= 0 and frame and frame != IMAGE:
        return ("o", object_id)
    return ("t", camera_id, track_id)


def _object_id(object_key: tuple) -> int:
    return object_key[1] if object_key[0] == "o" else -1


def _with_direction(event: ZoneEvent, direction: str) -> ZoneEvent:
    from dataclasses import replace

    return replace(event, direction=direction)


def _by(items: list[T], keep: Callable[[T], bool], key: Callable[[T], str]) -> dict[str, list[T]]:
    """``items`` that ``keep`` accepts, grouped by ``key`` (a camera or a frame), order kept."""
    out: dict[str, list[T]] = {}
    for item in items:
        if keep(item):
            out.setdefault(key(item), []).append(item)
    return out
