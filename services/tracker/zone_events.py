"""The tracker's zones and lines: each frame's tracks fed to the zone engine, its events published,
each object event given its zones, and the counts for Status. No Zenoh.

The engine (services/zones/engine.py) is pure; this part builds it from the settings' zone
tables (a ground plane fitted from point pairs where a ``[[ground]]`` gives them), feeds it in
the order frames are tracked (media-time order: the same events on every layout), and keeps
what an object's 'end' event needs once the engine has let the track go.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import MutableMapping
from typing import Literal, Protocol, cast

import msgspec

from services.tracker.events import ObjectEvent
from services.zones.engine import Sighting, ZoneEngine
from services.zones.engine import ZoneEvent as EngineEvent
from services.zones.homography import ground_planes
from services.zones.spec import GroundSpec, LineSpec, ZoneSettings, ZoneSpec, parse_zone_settings
from shared import messages as m

Direction = Literal["", "in", "out"]


class ZoneOutputs(Protocol):
    """Where zone events go (publish.ZenohOutputs in the service, a list in a test)."""

    def zone(self, msg: m.ZoneEvent) -> None: ...


def zone_settings(zones: list[ZoneSpec], lines: list[LineSpec], ground: list[GroundSpec]) -> ZoneSettings:
    """The tracker's zone tables, checked as a settings file's are (names used once, shapes that
    make sense, ground planes that fit): UsageError, one line, names the first problem."""
    tables = msgspec.to_builtins(ZoneSettings(zones=zones, lines=lines, ground=ground))
    settings = parse_zone_settings(tables)
    ground_planes(settings)
    return settings


def _sighting(t: m.Track) -> Sighting:
    x1, y1, x2, y2 = t.box
    p = t.position_m
    position = (p[0], p[1], p[2]) if p is not None else None
    return Sighting(
        track_id=t.track_id,
        label=t.label,
        box=(x1, y1, x2, y2),
        lost=t.state == "lost",
        object_id=t.object_id,
        position=position,
        position_frame=t.position_frame,
    )


class TrackerZones:
    """Zone and line events of the tracker's tracks.

    Args:
        settings: the checked zone tables.
        outputs: where each ``m.ZoneEvent`` goes (reliable, like object events).
        counters: the service's counters (``zone_events_<kind>``).
    """

    def __init__(self, settings: ZoneSettings, outputs: ZoneOutputs, counters: MutableMapping[str, int]):
        self.settings = settings
        self.planes = ground_planes(settings)
        self.engine = ZoneEngine(settings, self.planes)
        self.order = {zone.name: i for i, zone in enumerate(settings.zones)}
        self.outputs = outputs
        self.counters = counters
        self.entered: dict[tuple[str, int], list[str]] = {}
        """(camera, track) → zones it entered: its 'end' event's, once the engine let it go."""
        self.last_frame: dict[str, tuple[int, int]] = {}
        """camera → (seq, stamp) of its last frame: where its tracks end at end of stream."""

    def on_tracks(self, camera_id: str, seq: int, stamp_ns: int, tracks: list[m.Track], tracker_run: str) -> None:
        """One frame's tracks, in the order frames are tracked."""
        self.last_frame[camera_id] = (seq, stamp_ns)
        self._publish(self.engine.update(camera_id, seq, stamp_ns, [_sighting(t) for t in tracks]), tracker_run)

    def end_camera(self, camera_id: str, tracker_run: str) -> None:
        """Every track of the camera ended (end of stream, forgotten): objects inside exit."""
        seq, stamp_ns = self.last_frame.pop(camera_id, (0, 0))
        self._publish(self.engine.update(camera_id, seq, stamp_ns, []), tracker_run)

    def _publish(self, events: list[EngineEvent], tracker_run: str) -> None:
        for ev in events:
            if ev.kind == "enter":
                names = self.entered.setdefault((ev.camera_id, ev.track_id), [])
                if ev.name not in names:
                    names.append(ev.name)
                    names.sort(key=lambda n: self.order.get(n, len(self.order)))
            self.outputs.zone(
                m.ZoneEvent(
                    camera_id=ev.camera_id,
                    tracker=tracker_run,
                    kind=cast(m.ZoneEventKind, ev.kind),  # the engine's kinds are the message's
                    zone=ev.name,
                    direction=cast(Direction, ev.direction),
                    track_id=ev.track_id,
                    object_id=ev.object_id,
                    label=ev.label,
                    seq=ev.seq,
                    stamp_ns=ev.stamp_ns,
                    dwell_s=max(0.0, ev.dwell_s),
                    speed_mps=ev.speed_mps,
                    publish_ns=time.time_ns(),
                )
            )
            self.counters[f"zone_events_{ev.kind}"] += 1

    def with_zones(self, ev: ObjectEvent) -> ObjectEvent:
        """``ev`` with the zones its object is in now and has entered (an 'end': none now)."""
        key = (ev.camera_id, ev.track_id)
        if ev.kind == "end":
            return dataclasses.replace(ev, current_zones=(), entered_zones=tuple(self.entered.pop(key, ())))
        object_id = self.engine.object_of.get(key, -1)
        current, entered = self.engine.zones_of(ev.camera_id, ev.track_id, object_id)
        entered = sorted(set(entered) | set(self.entered.get(key, ())), key=lambda n: self.order.get(n, 0))
        return dataclasses.replace(ev, current_zones=tuple(current), entered_zones=tuple(entered))

    def fill_status(self, counters: MutableMapping[str, int], gauges: MutableMapping[str, float]) -> None:
        """The engine's counts: ``zone.<zone>.entered.<label>``, ``zone.<zone>.occupancy.<label>``
        (a gauge; 0 once the zone is empty) and ``line.<line>.<in|out>.<label>``."""
        zone_counters, zone_gauges = self.engine.status_counts()
        for key in [k for k in gauges if k.startswith("zone.") and k not in zone_gauges]:
            gauges[key] = 0.0
        counters.update(zone_counters)
        gauges.update(zone_gauges)

    def to_state(self) -> dict:
        """As builtins, for the tracker checkpoint."""
        return {
            "engine": self.engine.to_state(),
            "entered": [[cam, track, names] for (cam, track), names in self.entered.items()],
            "last_frame": [[cam, seq, stamp] for cam, (seq, stamp) in self.last_frame.items()],
        }

    def restore(self, state: dict) -> None:
        """Carry on from ``to_state``'s output; raises (KeyError, ValueError, ...) on a state it
        cannot read, and is then left as it was."""
        engine = ZoneEngine(self.settings, self.planes)
        engine.restore(state["engine"])
        entered = {(cam, int(track)): list(names) for cam, track, names in state["entered"]}
        last_frame = {cam: (int(seq), int(stamp)) for cam, seq, stamp in state["last_frame"]}
        self.engine, self.entered, self.last_frame = engine, entered, last_frame
