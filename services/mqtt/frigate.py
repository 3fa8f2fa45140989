"""visionmesh events and counts in Frigate's MQTT topic layout, so Home Assistant automations
written for Frigate work unchanged. Pure: messages in, (topic, payload, retain) out.

Topics, under ``<prefix>`` (default ``visionmesh``; Frigate's is ``frigate``):

- ``<prefix>/available``: ``online`` / ``offline`` (retained; ``offline`` is the broker's will);
- ``<prefix>/events``: JSON ``{"type": "new"|"update"|"end", "before": {...}, "after": {...}}``
  per tracked object, with Frigate's field names (``id``, ``camera``, ``label``, ``top_score``,
  ``start_time``, ``end_time``, ``current_zones``, ``entered_zones``, ``has_snapshot``…);
- ``<prefix>/<camera>/<label>``: how many such objects the camera sees now (retained);
- ``<prefix>/<camera>/<label>/snapshot``: the JPEG of the newest object's best view (retained);
- ``<prefix>/<zone>/<label>``: how many are inside the zone now (retained), and
  ``<prefix>/zones``: JSON per zone or line event (``enter``, ``exit``, ``loiter``, ``cross``).
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field

from shared import messages as m

Publication = tuple[str, bytes, bool]
"""(topic, payload, retain)."""


@dataclass
class FrigateLayout:
    prefix: str = "visionmesh"
    objects: dict[str, dict] = field(default_factory=dict)
    """Frigate id → the object's last 'after' state, until its end."""
    active: Counter[tuple[str, str]] = field(default_factory=Counter)
    """(camera, label) → objects it sees now."""
    in_zone: Counter[tuple[str, str]] = field(default_factory=Counter)
    """(zone, label) → objects inside now."""
    zones_of: dict[str, tuple[list[str], list[str]]] = field(default_factory=dict)
    """Frigate id → (current zones, entered zones), from the zone events."""
    counted_on: dict[str, tuple[str, str]] = field(default_factory=dict)
    """Frigate id → the (camera, label) its 'new' counted it on: a fused object handed over
    between cameras ends on another camera, and must leave the count it joined."""

    def availability(self, online: bool) -> Publication:
        return f"{self.prefix}/available", b"online" if online else b"offline", True

    def event(self, ev: m.TrackEvent) -> list[Publication]:
        """What one TrackEvent publishes: the event, and the camera's count where it changed."""
        object_id = _frigate_id(ev.camera_id, ev.tracker, ev.track_id, ev.object_id)
        current, entered = self.zones_of.get(object_id, ([], []))
        after = {
            "id": object_id,
            "camera": ev.camera_id,
            "cameras": list(ev.cameras) or [ev.camera_id],
            "label": ev.label,
            "score": round(ev.best_score, 4),
            "top_score": round(ev.best_score, 4),
            "box": [round(v, 1) for v in ev.best_box],
            "frame_time": ev.stamp_ns / 1e9,
            "start_time": ev.first_seen_ns / 1e9,
            "end_time": ev.last_seen_ns / 1e9 if ev.kind == "end" else None,
            "frames_seen": ev.frames_seen,
            "current_zones": list(current),
            "entered_zones": list(entered),
            "has_snapshot": bool(ev.thumbnail_jpeg),
            "false_positive": False,
            "position_m": ev.position_m,
            "position_frame": ev.position_frame or None,
        }
        before = self.objects.get(object_id, after)
        out: list[Publication] = [
            (f"{self.prefix}/events", _json({"type": ev.kind, "before": before, "after": after}), False)
        ]
        if ev.kind == "new":
            key = self.counted_on[object_id] = (ev.camera_id, ev.label)
            self.objects[object_id] = after
            self.active[key] += 1
            out.append(self._count(*key, self.active[key]))
        elif ev.kind == "end" and object_id in self.objects:
            key = self.counted_on.pop(object_id)
            del self.objects[object_id]
            self.zones_of.pop(object_id, None)
            self.active[key] = max(0, self.active[key] - 1)
            out.append(self._count(*key, self.active[key]))
        elif object_id in self.objects:
            self.objects[object_id] = after
        if ev.thumbnail_jpeg and ev.kind in ("new", "update"):
            topic = f"{self.prefix}/{_level(ev.camera_id)}/{_level(ev.label)}/snapshot"
            out.append((topic, bytes(ev.thumbnail_jpeg), True))
        return out

    def zone_event(self, ev: m.ZoneEvent) -> list[Publication]:
        """What one zone or line event publishes: the event, and the zone's count where it changed."""
        object_id = _frigate_id(ev.camera_id, ev.tracker, ev.track_id, ev.object_id)
        body = {**m.to_builtins(ev), "id": object_id}
        out: list[Publication] = [(f"{self.prefix}/zones", _json(body), False)]
        kind, zone, label = ev.kind, ev.zone, ev.label
        current, entered = self.zones_of.setdefault(object_id, ([], []))
        if kind == "enter":
            if zone not in current:
                current.append(zone)
            if zone not in entered:
                entered.append(zone)
            self.in_zone[(zone, label)] += 1
            out.append(self._count(zone, label, self.in_zone[(zone, label)]))
        elif kind == "exit":
            if zone in current:
                current.remove(zone)
            self.in_zone[(zone, label)] = max(0, self.in_zone[(zone, label)] - 1)
            out.append(self._count(zone, label, self.in_zone[(zone, label)]))
        return out

    def _count(self, where: str, label: str, n: int) -> Publication:
        return f"{self.prefix}/{_level(where)}/{_level(label)}", str(n).encode(), True


def _frigate_id(camera_id: str, tracker: str, track_id: int, object_id: int) -> str:
    """One id per object: the fused object's across cameras, else the camera's track's."""
    return f"object-{object_id}" if object_id >= 0 else f"{camera_id}-{tracker}-{track_id}"


def _level(name: str) -> str:
    """``name`` as one MQTT topic level: '/', '+' and '#' would split it or be wildcards."""
    return name.replace("/", "_").replace("+", "_").replace("#", "_")


def _json(value: dict) -> bytes:
    return json.dumps(value, separators=(",", ":")).encode()
