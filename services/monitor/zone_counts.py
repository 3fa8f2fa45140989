"""The monitor's counts per zone and line: occupancy now, entered, and crossed in/out, per label.
Pure, no Zenoh.

Two sources, as for the frame counts: the tracker's Status (the authority, which a restarted
monitor reads back at once) and the ZoneEvents on ``vm/<cam>/zones`` (immediate). The tracker's
names (services/zones/engine.py ``status_counts()``):

- ``counters["zone.<zone>.entered.<label>"]``, ``gauges["zone.<zone>.occupancy.<label>"]``,
- ``counters["line.<line>.<in|out>.<label>"]``.

A count that only goes up (entered, crossed) is the more of the two: the tracker's total as of
its last Status, and the events this monitor saw. Occupancy is the tracker's gauge plus the
enters less the exits seen since that Status (the events are newer), never below 0; the engine
leaves out the gauge of a zone that is empty now, so a zone and label the Status counts entries
of but has no gauge for has occupancy 0.

Each ZoneEvent is counted once (a restarted tracker may send one again), and the zones and lines
that the settings do not declare are kept up to ``max_shapes`` (``zones_refused`` the rest).
"""

from __future__ import annotations

from collections import Counter, OrderedDict
from collections.abc import Callable

from services.monitor.limits import LabelCap
from services.zones.spec import LineSpec, ZoneSpec
from shared import messages as m

Key = tuple[str, str, str]
"""(quantity, zone or line, label): quantity 'entered', 'occupancy', 'in' or 'out'."""
ZONE_QUANTITIES = ("entered", "occupancy")
LINE_QUANTITIES = ("in", "out")
MAX_EVENT_IDS = 100_000
"""ZoneEvents remembered to drop the ones a restarted tracker sends again."""


def parse_key(key: str) -> Key | None:
    """A tracker Status key in the zone engine's names, as (quantity, name, label); None for any
    other key. Names may hold dots: the quantity is the last ``.<quantity>.`` in the key."""
    head, _, rest = key.partition(".")
    quantities = ZONE_QUANTITIES if head == "zone" else LINE_QUANTITIES if head == "line" else ()
    best: Key | None = None
    for quantity in quantities:
        name, sep, label = rest.rpartition(f".{quantity}.")
        if sep and name and label and (best is None or len(name) > len(best[1])):
            best = (quantity, name, label)
    return best


def _event_key(ev: m.ZoneEvent) -> Key | None:
    """The count a ZoneEvent adds to (exit: occupancy, taken off; loiter: none)."""
    if ev.kind == "enter":
        return ("entered", ev.zone, ev.label)
    if ev.kind == "cross" and ev.direction:
        return (ev.direction, ev.zone, ev.label)
    return None


class ZoneCounts:
    """Counts of the settings' zones and lines (and of those only the tracker names), and their
    geometry for drawing. ``on_zone_event`` is told of each event counted (the events log)."""

    def __init__(
        self,
        zones: list[ZoneSpec],
        lines: list[LineSpec],
        labels: LabelCap,
        counters: dict[str, int],
        max_shapes: int = 256,
        on_zone_event: Callable[[m.ZoneEvent], None] | None = None,
    ):
        self.zones = {z.name: z for z in zones}
        self.lines = {line.name: line for line in lines}
        self.labels, self.counters, self.max_shapes = labels, counters, max_shapes
        self.on_zone_event = on_zone_event
        self.cameras: dict[str, str] = {}  # name -> camera, from the events (the spec's when declared)
        self.learned: dict[str, str] = {}  # name -> "zone" | "line", for shapes only the tracker names
        self.reported: dict[str, dict[Key, float]] = {}  # tracker instance -> its counts
        self.seen: Counter[Key] = Counter()  # from the events this monitor counted
        self.since_status: Counter[Key] = Counter()  # occupancy change since the tracker's Status
        self.event_ids: OrderedDict[tuple, None] = OrderedDict()
        self.evicted = 0

    # -- input ---------------------------------------------------------------------------------
    def _admit(self, name: str, kind: str) -> bool:
        """Whether counts of shape ``name`` are kept: a declared one, or one of ``max_shapes``."""
        if name in self.zones or name in self.lines or name in self.learned:
            return True
        if len(self.zones) + len(self.lines) + len(self.learned) >= self.max_shapes:
            self.counters["zones_refused"] = self.counters.get("zones_refused", 0) + 1
            return False
        self.learned[name] = kind
        return True

    def on_status(self, status: m.Status) -> None:
        """A tracker's Status: its zone and line counts become its latest report."""
        if status.service != "tracker":
            return
        report: dict[Key, float] = {}
        for key, value in (*status.counters.items(), *status.gauges.items()):
            parsed = parse_key(key)
            if parsed is None or not self._admit(parsed[1], "line" if parsed[0] in LINE_QUANTITIES else "zone"):
                continue
            parsed = (parsed[0], parsed[1], self.labels(parsed[2]))
            report[parsed] = report.get(parsed, 0) + value
        for quantity, name, label in list(report):
            if quantity == "entered":  # the engine leaves an empty zone's gauge out: it is 0
                report.setdefault(("occupancy", name, label), 0)
        for counted in report:
            if counted[0] == "occupancy":
                self.since_status.pop(counted, None)  # the gauge now includes what came before
        if report or status.instance in self.reported:
            self.reported[status.instance] = report

    def on_event(self, ev: m.ZoneEvent) -> bool:
        """Count a ZoneEvent once; False for one already counted or a shape refused."""
        ident = (ev.tracker, ev.kind, ev.zone, ev.direction, ev.track_id, ev.object_id, ev.seq)
        if ident in self.event_ids:
            self.counters["zone_events_duplicate"] = self.counters.get("zone_events_duplicate", 0) + 1
            return False
        if not self._admit(ev.zone, "line" if ev.kind == "cross" else "zone"):
            return False
        self.event_ids[ident] = None
        while len(self.event_ids) > MAX_EVENT_IDS:
            self.event_ids.popitem(last=False)
            self.evicted += 1
        self.cameras.setdefault(ev.zone, ev.camera_id)
        label = self.labels(ev.label)
        key = _event_key(ev)
        if key is not None:
            key = (key[0], key[1], label)
            self.seen[key] += 1
        if ev.kind in ("enter", "exit"):
            self.since_status[("occupancy", ev.zone, label)] += 1 if ev.kind == "enter" else -1
        if self.on_zone_event is not None:
            self.on_zone_event(ev)
        return True

    # -- output --------------------------------------------------------------------------------
    def _reported(self) -> Counter[Key]:
        total: Counter[Key] = Counter()
        for report in self.reported.values():
            total.update(report)
        return total

    def values(self) -> dict[Key, int]:
        """Every count, by (quantity, name, label)."""
        told = self._reported()
        out: dict[Key, int] = {}
        for key in set(told) | set(self.seen) | set(self.since_status):
            if key[0] == "occupancy":
                out[key] = max(0, int(told.get(key, 0) + self.since_status.get(key, 0)))
            else:
                out[key] = int(max(told.get(key, 0), self.seen.get(key, 0)))
        return out

    def camera(self, name: str) -> str:
        """The camera a shape belongs to: its spec's, else the one its events came from ('' for a
        ground shape seen by none yet)."""
        spec = self.zones.get(name) or self.lines.get(name)
        return (spec.camera if spec is not None else "") or self.cameras.get(name, "")

    def snapshot(self) -> dict:
        """``{"zones": {name: {camera, frame, occupancy, entered}}, "lines": {name: {camera, frame,
        in, out}}}``, each count ``{label: n}``, JSON-ready and sorted."""
        zones: dict[str, dict] = {n: {"occupancy": {}, "entered": {}} for n in self.zones}
        lines: dict[str, dict] = {n: {"in": {}, "out": {}} for n in self.lines}
        for name, kind in self.learned.items():
            (zones if kind == "zone" else lines)[name] = (
                {"occupancy": {}, "entered": {}} if kind == "zone" else {"in": {}, "out": {}}
            )
        for (quantity, name, label), n in sorted(self.values().items()):
            into = zones if quantity in ZONE_QUANTITIES else lines
            if name in into:
                into[name][quantity][label] = n
        for table in (zones, lines):
            for name, entry in table.items():
                spec = self.zones.get(name) or self.lines.get(name)
                entry["camera"] = self.camera(name)
                entry["frame"] = spec.frame if spec is not None else ""
        return {"zones": dict(sorted(zones.items())), "lines": dict(sorted(lines.items()))}

    def geometry(self) -> dict:
        """``/api/zones``: each zone's and line's shape, as the settings give it, with its counts."""
        counts = self.snapshot()
        zones = []
        for name, entry in counts["zones"].items():
            spec = self.zones.get(name)
            shape = {"polygon": spec.polygon, "circle": spec.circle, "labels": spec.labels} if spec else {}
            zones.append({"name": name, **shape, **entry})
        lines = []
        for name, entry in counts["lines"].items():
            line = self.lines.get(name)
            shape = {"start": line.start, "end": line.end, "labels": line.labels} if line else {}
            lines.append({"name": name, **shape, **entry})
        return {"zones": zones, "lines": lines}
