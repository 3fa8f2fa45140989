"""The monitor's measurements: pure, I/O-free, bounded memory.

Rates and latency percentiles are over a sliding time window, with a hard cap on samples.
Whole-run totals (frames seen per stage, seq gaps) are plain counters, so a finite run's
summary is exact however long it ran.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from services.monitor.space import CameraSpace
from shared import messages as m

STAGES = ("frame", "detections", "tracks")


class SlidingWindow:
    """(time, value) samples of the last ``window_s`` seconds, at most ``max_samples``."""

    def __init__(self, window_s: float = 10.0, max_samples: int = 4096):
        self.window_ns = int(window_s * 1e9)
        self.samples: deque[tuple[int, float]] = deque(maxlen=max_samples)

    def add(self, now_ns: int, value: float = 0.0) -> None:
        """Record a sample (a value, or only an arrival) at ``now_ns``."""
        self.samples.append((now_ns, value))

    def _prune(self, now_ns: int) -> None:
        while self.samples and now_ns - self.samples[0][0] > self.window_ns:
            self.samples.popleft()

    def rate(self, now_ns: int) -> float:
        """Samples a second over the window ending at ``now_ns``; 0.0 with fewer than two."""
        self._prune(now_ns)
        if len(self.samples) < 2:
            return 0.0
        span = (self.samples[-1][0] - self.samples[0][0]) / 1e9
        return (len(self.samples) - 1) / span if span > 0 else 0.0

    def percentiles(self, now_ns: int, qs=(50, 95, 99)) -> dict[str, float]:
        """The window's values at the percentiles ``qs`` (``p50``...) and their ``mean``; {}
        when the window is empty."""
        self._prune(now_ns)
        if not self.samples:
            return {}
        values = np.fromiter((v for _, v in self.samples), float, len(self.samples))
        return {f"p{q}": float(v) for q, v in zip(qs, np.percentile(values, qs))} | {"mean": float(values.mean())}


class SeqCounter:
    """Distinct seqs seen and the gaps between them (frames this stage never saw).

    Several detector replicas deliver out of order, so a seq below the highest one is still new
    unless it was seen already (within a bounded memory of recent seqs). A new camera run
    (``stream``) starts its seqs again: its gaps are counted on their own. So does a seq more
    than ``MAX_JUMP`` ahead of the highest or ``MEMORY`` behind it (a forged 2^63, a camera
    rejoined much later): counted in ``jumps``, it starts a new segment instead of making every
    later seq look old.
    """

    MEMORY = 4096
    MAX_JUMP = 100_000

    def __init__(self):
        self.count = 0
        self.duplicates = 0
        self.out_of_order = 0
        self.restarts = 0
        self.jumps = 0
        self.stream = ""
        self.first: int | None = None
        self.last: int | None = None
        self._closed_gaps = 0
        self._segment = 0
        self._recent: set[int] = set()
        self._order: deque[int] = deque()

    def add(self, seq: int, stream: str = "") -> bool:
        """False for a seq seen already (counted as a duplicate, not a new frame)."""
        if stream != self.stream:
            if self.stream:
                self.restarts += 1
                self._new_segment()
            self.stream = stream
        elif self.last is not None and not -self.MEMORY <= seq - self.last <= self.MAX_JUMP:
            self.jumps += 1
            self._new_segment()
        if seq in self._recent:
            self.duplicates += 1
            return False
        if self.last is not None and seq < self.last:
            self.out_of_order += 1
        self._recent.add(seq)
        self._order.append(seq)
        if len(self._order) > self.MEMORY:
            self._recent.discard(self._order.popleft())
        self.first = seq if self.first is None else min(self.first, seq)
        self.last = seq if self.last is None else max(self.last, seq)
        self.count += 1
        self._segment += 1
        return True

    def _new_segment(self) -> None:
        self._closed_gaps = self.gaps
        self.first = self.last = None
        self._segment = 0
        self._recent.clear()
        self._order.clear()

    @property
    def gaps(self) -> int:
        """Seqs never seen between the first and the last seen, summed over the camera's runs."""
        if self.last is None or self.first is None:
            return self._closed_gaps
        return self._closed_gaps + self.last - self.first + 1 - self._segment


@dataclass
class StageStats:
    """One stage's (frame, detections or tracks) seqs, arrival rate and latency."""

    window_s: float = 10.0
    seqs: SeqCounter = field(default_factory=SeqCounter)
    arrivals: SlidingWindow = field(init=False)
    latency_ms: SlidingWindow = field(init=False)

    def __post_init__(self):
        self.arrivals = SlidingWindow(self.window_s)
        self.latency_ms = SlidingWindow(self.window_s)

    def add(self, seq: int, stamp_ns: int, now_ns: int, stream: str = "") -> bool:
        """Count a message of this stage, its arrival and its latency from ``stamp_ns``; False
        (nothing counted) for a duplicate seq."""
        if not self.seqs.add(seq, stream):
            return False
        self.arrivals.add(now_ns)
        self.latency_ms.add(now_ns, (now_ns - stamp_ns) / 1e6)
        return True


class CameraStats:
    """Everything the monitor measures of one camera: per stage, events, unique objects,
    tracks for the view."""

    MAX_IDS_PER_LABEL = 100_000
    """Distinct objects remembered per label; beyond it each ``new`` event counts once more."""

    def __init__(self, camera_id: str, window_s: float = 10.0, labels=None):
        """``labels``: maps an event's label to the one counted (a cardinality cap, shared by
        every camera of a monitor); None counts labels as they come."""
        self.camera_id = camera_id
        self.labels = labels
        self.stages = {s: StageStats(window_s) for s in STAGES}
        self.inference_ms = SlidingWindow(window_s)
        self.active_tracks = 0
        self.unique: dict[str, set[tuple[str, int]]] = {}
        self._unique_beyond: dict[str, int] = {}
        self.events = {"new": 0, "update": 0, "end": 0}
        self.end_of_stream_seq: int | None = None
        self.last_tracks = None
        self.trails: dict[int, deque] = {}
        self.space = CameraSpace()  # its pose and its tracks' 3D positions

    def on_frame(self, seq: int, stamp_ns: int, now_ns: int, stream: str = "") -> None:
        """Count a frame header arriving at ``now_ns``, its latency from ``stamp_ns``."""
        self.stages["frame"].add(seq, stamp_ns, now_ns, stream)

    def on_detections(self, msg, now_ns: int) -> None:
        # Latency from when the camera read the frame: a recorded source's stamp is media time.
        """Count a Detections and its inference time (a duplicate seq: nothing)."""
        if self.stages["detections"].add(msg.seq, msg.frame_read_ns or msg.stamp_ns, now_ns, msg.stream):
            self.inference_ms.add(now_ns, msg.inference_ms)

    def on_tracks(self, msg, now_ns: int) -> None:
        """Count a Tracks (a duplicate seq: nothing); keep it as the latest for the view, with
        the trail of each track's centre, and place its tracks in space."""
        if not self.stages["tracks"].add(msg.seq, msg.frame_read_ns or msg.stamp_ns, now_ns, msg.stream):
            return
        self.active_tracks = sum(1 for t in msg.tracks if t.state == "tracked")
        self.last_tracks = msg
        self.space.on_tracks(msg.tracks)
        live = set()
        for t in msg.tracks:
            trail = self.trails.setdefault(t.track_id, deque(maxlen=30))
            trail.append(((t.box[0] + t.box[2]) / 2, (t.box[1] + t.box[3]) / 2))
            live.add(t.track_id)
        for track_id in [k for k in self.trails if k not in live]:
            del self.trails[track_id]

    def on_event(self, event, label: str | None = None) -> None:
        """``label``: the event's label as the caller's cardinality cap maps it."""
        self.events[event.kind] = self.events.get(event.kind, 0) + 1
        if event.kind == "new":
            if label is None:
                label = event.label if self.labels is None else self.labels(event.label)
            ids = self.unique.setdefault(label, set())
            if len(ids) < self.MAX_IDS_PER_LABEL:
                ids.add((event.tracker, event.track_id))
            elif (event.tracker, event.track_id) not in ids:
                self._unique_beyond[label] = self._unique_beyond.get(label, 0) + 1

    def unique_counts(self) -> dict[str, int]:
        """Distinct objects seen per label (by tracker run and track id), sorted by label, those
        past the per-label cap included."""
        return {label: len(ids) + self._unique_beyond.get(label, 0) for label, ids in sorted(self.unique.items())}

    def finished(self) -> bool:
        """A finite run is over once tracks for its last frame have arrived."""
        last = self.stages["tracks"].seqs.last
        return self.end_of_stream_seq is not None and (
            self.end_of_stream_seq < 0 or (last is not None and last >= self.end_of_stream_seq)
        )

    def snapshot(self, now_ns: int) -> dict:
        """The camera's statistics at ``now_ns``, JSON-ready: its entry in /api/stats."""
        stages = {}
        for name, st in self.stages.items():
            stages[name] = {
                "fps": round(st.arrivals.rate(now_ns), 2),
                "frames": st.seqs.count,
                "seq_gaps": st.seqs.gaps,
                "duplicates": st.seqs.duplicates,
                "out_of_order": st.seqs.out_of_order,
                "last_seq": st.seqs.last,
                "camera_restarts": st.seqs.restarts,
                "seq_jumps": st.seqs.jumps,
            }
        frames = self.stages["frame"].seqs.count
        detected = self.stages["detections"].seqs.count
        tracked = self.stages["tracks"].seqs.count
        expected = (self.end_of_stream_seq + 1) if self.end_of_stream_seq is not None else None
        return {
            "camera_id": self.camera_id,
            "stages": stages,
            "frames_in": frames,
            "frames_detected": detected,
            "frames_tracked": tracked,
            "lost": {
                "frame": (expected - frames) if expected is not None else self.stages["frame"].seqs.gaps,
                "detections": max(0, frames - detected),
                "tracks": max(0, detected - tracked),
            },
            "latency_ms": {
                "frame": _rounded(self.stages["frame"].latency_ms.percentiles(now_ns)),
                "detections": _rounded(self.stages["detections"].latency_ms.percentiles(now_ns)),
                "tracks": _rounded(self.stages["tracks"].latency_ms.percentiles(now_ns)),
            },
            "inference_ms": _rounded(self.inference_ms.percentiles(now_ns)),
            "active_tracks": self.active_tracks,
            "unique": self.unique_counts(),
            "events": dict(self.events),
            "end_of_stream_seq": self.end_of_stream_seq,
            **self.space.snapshot(),
        }


def _rounded(d: dict[str, float]) -> dict[str, float]:
    return {k: round(v, 2) for k, v in d.items()}


@dataclass
class ServiceState:
    """What the monitor knows of one service instance: up or down, restarts, last Status."""

    service: str
    instance: str
    up: bool = False
    restarts: int = 0
    changed_ns: int = 0
    appearances: int = 0
    last_status: m.Status | None = None

    def snapshot(self) -> dict:
        """The instance, JSON-ready: up or down, restarts, and its last Status's state, host,
        counters and gauges; one still starting also says what it is doing (``starting``)."""
        st = self.last_status
        out = {
            "service": self.service,
            "instance": self.instance,
            "up": self.up,
            "restarts": self.restarts,
            "since_ns": self.changed_ns,
            "state": st.state if st is not None else ("ready" if self.up else "down"),
            "host": st.host if st is not None else "",
            "counters": dict(st.counters) if st is not None else {},
            "gauges": {k: round(v, 3) for k, v in st.gauges.items()} if st is not None else {},
        }
        if st is not None and st.state == "starting":
            out["starting"] = st.info.get("starting", "")
        if st is not None and st.state == "error":
            out["error"] = st.info.get("error") or st.info.get("last_error", "")
        return out


class Services:
    """Up/down state and restarts of every instance, from liveliness PUT/DELETE.

    At most ``cap`` instances: once full, an instance that is down (or never had a token) and
    silent for ``ttl_s`` makes room (evicted: counted, and ``on_evict(service, instance)`` told);
    a new one beyond that is refused and counted.
    """

    def __init__(self, cap: int = 256, ttl_s: float = 60.0, on_evict: Callable[[str, str], None] | None = None):
        self.by_key: dict[tuple[str, str], ServiceState] = {}
        self.cap, self.ttl_ns = cap, int(ttl_s * 1e9)
        self.refused = 0
        self.evicted = 0
        self.on_evict = on_evict
        self._heard: dict[tuple[str, str], int] = {}

    def _get(self, service: str, instance: str, now_ns: int) -> ServiceState | None:
        key = (service, instance)
        if key not in self.by_key:
            if len(self.by_key) >= self.cap:
                for old in [k for k, t in self._heard.items() if not self.by_key[k].up and now_ns - t > self.ttl_ns]:
                    del self.by_key[old], self._heard[old]
                    self.evicted += 1
                    if self.on_evict is not None:
                        self.on_evict(*old)
            if len(self.by_key) >= self.cap:
                self.refused += 1
                return None
            self.by_key[key] = ServiceState(service, instance)
        self._heard[key] = now_ns
        return self.by_key[key]

    def on_token(self, service: str, instance: str, alive: bool, now_ns: int) -> None:
        """A liveliness token came (``alive``) or went; a return counts as a restart. Nothing for
        an instance past the cap (counted in ``refused``)."""
        st = self._get(service, instance, now_ns)
        if st is None:
            return
        if alive and not st.up:
            st.appearances += 1
            st.restarts = st.appearances - 1
        if alive != st.up:
            st.up, st.changed_ns = alive, now_ns

    def on_status(self, status, now_ns: int | None = None) -> None:
        """Keep the instance's latest Status (nothing for one past the cap)."""
        st = self._get(status.service, status.instance, status.stamp_ns if now_ns is None else now_ns)
        if st is not None:
            st.last_status = status

    def snapshot(self) -> list[dict]:
        """Every instance's snapshot, sorted by (service, instance)."""
        return [s.snapshot() for _, s in sorted(self.by_key.items())]
