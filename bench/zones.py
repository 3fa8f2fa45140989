"""What zones and lines cost per frame: 20 tracks, 10 zones and 4 lines.

Ours: ``services/zones/engine.py`` on a frame of 20 moving tracks against 10 polygon zones and 4
lines (with inertia, loitering and label filters on). Anchor: supervision's ``PolygonZone`` and
``LineZone`` (bench extra) doing the same counting for the same tracks, where it is installed.
This thread's CPU time per frame, interleaved reps, medians. Target: ≤ 0.2 ms a frame.

    python -m bench --only zones
"""

from __future__ import annotations

import math
import time

import numpy as np

from bench.common import Row, interleaved, median
from services.zones.engine import Sighting, ZoneEngine
from services.zones.spec import parse_zone_settings

BENCH = "zones"
N_TRACKS, N_ZONES, N_LINES = 20, 10, 4
WIDTH, HEIGHT = 1280, 720
TARGET_MS = 0.2


def _zone_tables() -> dict:
    zones = []
    for i in range(N_ZONES):
        x, y = 40 + (i % 5) * 240, 60 + (i // 5) * 320
        square = [[x, y], [x + 200, y], [x + 220, y + 260], [x - 20, y + 260]]
        zones.append({"name": f"z{i}", "camera": "cam0", "polygon": square, "inertia_s": 0.2, "loiter_s": 5})
    lines = [
        {"name": f"l{i}", "camera": "cam0", "start": [100 + 300 * i, 50], "end": [150 + 300 * i, 700]}
        for i in range(N_LINES)
    ]
    return {"zones": zones, "lines": lines}


def _frames(n: int) -> list[list[Sighting]]:
    """20 people walking on circles across the image, 30 fps."""
    rng = np.random.default_rng(1)
    centre = rng.uniform([200, 150], [1080, 570], (N_TRACKS, 2))
    radius, phase = rng.uniform(50, 300, N_TRACKS), rng.uniform(0, 2 * math.pi, N_TRACKS)
    frames = []
    for f in range(n):
        sightings = []
        for t in range(N_TRACKS):
            a = phase[t] + f * 0.02
            x, y = centre[t, 0] + radius[t] * math.cos(a), centre[t, 1] + radius[t] * math.sin(a)
            sightings.append(Sighting(t, "person", (x - 20, y - 120, x + 20, y)))
        frames.append(sightings)
    return frames


def _ours(frames: list[list[Sighting]]) -> float:
    engine = ZoneEngine(parse_zone_settings(_zone_tables()))
    t0 = time.thread_time()
    for i, sightings in enumerate(frames):
        engine.update("cam0", i, i * 33_333_333, sightings)
    return (time.thread_time() - t0) * 1e3 / len(frames)


def _supervision(frames: list[list[Sighting]]):
    import supervision as sv

    tables = _zone_tables()
    zones = [sv.PolygonZone(np.array(z["polygon"], dtype=np.int32)) for z in tables["zones"]]
    lines = [sv.LineZone(sv.Point(*ln["start"]), sv.Point(*ln["end"])) for ln in tables["lines"]]
    dets = [
        sv.Detections(
            xyxy=np.array([s.box for s in sightings], dtype=np.float32),
            class_id=np.zeros(len(sightings), dtype=int),
            tracker_id=np.array([s.track_id for s in sightings]),
        )
        for sightings in frames
    ]

    def run() -> float:
        t0 = time.thread_time()
        for d in dets:
            for zone in zones:
                zone.trigger(d)
            for line in lines:
                line.trigger(d)
        return (time.thread_time() - t0) * 1e3 / len(dets)

    return run


def run(quick: bool = False) -> list[Row]:
    frames = _frames(300 if quick else 1500)
    runs = {"ours": lambda: _ours(frames)}
    note = f"{N_TRACKS} tracks, {N_ZONES} zones, {N_LINES} lines; thread CPU time per frame"
    try:
        runs["supervision"] = _supervision(frames)
    except ImportError:
        note += "; supervision not installed (pip install -e '.[bench]'), so no anchor"
    values = interleaved(runs, 3 if quick else 7)
    ours = median(values["ours"])
    anchor = median(values["supervision"]) if "supervision" in values else None
    row = Row(BENCH, "zones+lines per frame", ours, anchor, "supervision PolygonZone+LineZone", "ms")
    row.target, row.met, row.note = f"<= {TARGET_MS} ms", ours <= TARGET_MS, note
    row.samples = {k: [round(v, 4) for v in vs] for k, vs in values.items()}
    return [row]


if __name__ == "__main__":
    for r in run(quick=True):
        print(r)
