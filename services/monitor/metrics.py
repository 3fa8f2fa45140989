"""Prometheus metrics, with prometheus_client doing the exposition format.

Counts that the monitor only copies from the services' Status (restarts, decode errors,
skipped frames, CPU seconds) are counters that are set, not incremented: ``CopiedCounter``.
No ``_created`` series (prometheus_client's own default would add one per counter).
"""

from __future__ import annotations

import contextlib
import os
import socket
from collections.abc import Callable, Container
from importlib.metadata import PackageNotFoundError, version

from prometheus_client import (
    CONTENT_TYPE_LATEST,  # noqa: F401  (re-exported for the web app)
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    disable_created_metrics,
    generate_latest,
)
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily
from prometheus_client.registry import Collector

from services.monitor.detector_counts import ALL_CAMERAS, detector_counts, skipped

LATENCY_BUCKETS = (0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0, 2.0, 5.0)

DETECTOR_COUNTS = {
    "frames_detected": "Frames a detector inferred, per camera ('' for a total not split by camera)",
    "frames_gate_skipped": "Frames a detector did not infer because its motion gate saw nothing move, per camera",
    "frames_dropped": "Frames a detector's live flow dropped for a newer one, per camera",
}
"""The detectors' three counts, as ``visionmesh_detector_<count>_total``."""

disable_created_metrics()


class CopiedCounter(Collector):
    """A counter whose value is copied from elsewhere: ``labels(...).set(total)``."""

    def __init__(self, name: str, doc: str, labelnames: list[str], registry: CollectorRegistry):
        self.name, self.doc, self.labelnames = name, doc, labelnames
        self.values: dict[tuple[str, ...], float] = {}
        registry.register(self)

    def labels(self, *values: str) -> _Setter:
        """The series with these label values, to ``.set(total)``."""
        return _Setter(self.values, tuple(values))

    def remove_where(self, label: str, value: str, **also: str) -> None:
        """Drop every series whose ``label`` is ``value`` (a forgotten camera), and whose other
        labels are as ``also`` says."""
        wanted = {self.labelnames.index(label): value} | {self.labelnames.index(k): v for k, v in also.items()}
        for key in [k for k in self.values if all(k[i] == v for i, v in wanted.items())]:
            del self.values[key]

    def collect(self):
        """The series, for the registry (prometheus_client calls it)."""
        family = CounterMetricFamily(self.name, self.doc, labels=self.labelnames)
        for labels, value in sorted(self.values.items()):
            family.add_metric(list(labels), value)
        yield family


class ZoneSeries(Collector):
    """The zone and line counts, read at each scrape from ``read()`` (``ZoneCounts.snapshot``
    under the monitor's lock): occupancy now, entered and crossed per camera, shape and label."""

    def __init__(self, read: Callable[[], dict], registry: CollectorRegistry):
        self.read = read
        registry.register(self)

    def collect(self):
        """The series, for the registry (prometheus_client calls it)."""
        counts = self.read()
        shape = ["camera", "zone", "label"]
        occupancy = GaugeMetricFamily("visionmesh_zone_occupancy", "Objects in the zone now", labels=shape)
        entered = CounterMetricFamily("visionmesh_zone_entered", "Objects that entered the zone", labels=shape)
        crossed = CounterMetricFamily(
            "visionmesh_line_crossed",
            "Objects that crossed the line ('in': from the left of start→end to its right)",
            labels=["camera", "line", "direction", "label"],
        )
        for name, zone in counts.get("zones", {}).items():
            for label, n in zone["occupancy"].items():
                occupancy.add_metric([zone["camera"], name, label], n)
            for label, n in zone["entered"].items():
                entered.add_metric([zone["camera"], name, label], n)
        for name, line in counts.get("lines", {}).items():
            for direction in ("in", "out"):
                for label, n in line[direction].items():
                    crossed.add_metric([line["camera"], name, direction, label], n)
        yield from (occupancy, entered, crossed)


class _Setter:
    def __init__(self, values: dict, key: tuple[str, ...]):
        self._values, self._key = values, key

    def set(self, value: float) -> None:
        self._values[self._key] = float(value)


def package_version() -> str:
    """visionmesh's installed version, or 'unknown' where it is not installed."""
    try:
        return version("visionmesh")
    except PackageNotFoundError:
        return "unknown"


def process_usage(pid: int) -> tuple[float, int] | None:
    """(CPU seconds, resident bytes) of process ``pid`` on this host, from /proc; None if gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rpartition(b")")[2].split()
        with open(f"/proc/{pid}/statm", "rb") as f:
            resident_pages = int(f.read().split()[1])
    except (OSError, IndexError, ValueError):
        return None
    ticks = os.sysconf("SC_CLK_TCK")
    cpu_s = (int(fields[11]) + int(fields[12])) / ticks  # utime + stime, after the name
    return cpu_s, resident_pages * os.sysconf("SC_PAGE_SIZE")


class Metrics:
    """The monitor's Prometheus metrics, in a registry of their own (/metrics)."""

    def __init__(self):
        self.registry = CollectorRegistry()
        r = self.registry
        self.frames = Counter("visionmesh_frames", "Frames seen per stage", ["camera", "stage"], registry=r)
        self.dropped = Counter(
            "visionmesh_frames_dropped", "Frames a stage never saw (seq gaps)", ["camera", "stage"], registry=r
        )
        self.latency = Histogram(
            "visionmesh_latency_seconds",
            "Capture-to-stage latency",
            ["camera", "stage"],
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.inference = Histogram(
            "visionmesh_inference_seconds", "Model inference time", ["camera"], buckets=LATENCY_BUCKETS, registry=r
        )
        self.active_tracks = Gauge("visionmesh_active_tracks", "Tracks currently tracked", ["camera"], registry=r)
        self.unique = Gauge(
            "visionmesh_unique_objects", "Distinct objects since start", ["camera", "label"], registry=r
        )
        self.events = Counter("visionmesh_track_events", "Track events", ["camera", "kind"], registry=r)
        self.up = Gauge(
            "visionmesh_service_up",
            "1 while the service's liveliness token exists",
            ["service", "instance"],
            registry=r,
        )
        self.restarts = CopiedCounter(
            "visionmesh_service_restarts", "Times the service came back", ["service", "instance"], r
        )
        self.decode_errors = CopiedCounter(
            "visionmesh_decode_errors", "Rejected messages, per service", ["service", "instance"], r
        )
        self.skipped = CopiedCounter(
            "visionmesh_frames_skipped",
            "Frames a detector did not infer (live flow: a newer one came; --motion-gate: no motion),"
            " per camera ('' for a detector's total not split by camera)",
            ["camera", "service", "instance"],
            r,
        )
        # The three counts that stay separate (detector_counts.py), each as its detector says.
        self.detector_frames = {
            quantity: CopiedCounter(f"visionmesh_detector_{quantity}", doc, ["camera", "service", "instance"], r)
            for quantity, doc in DETECTOR_COUNTS.items()
        }
        self.cpu = CopiedCounter(
            "visionmesh_process_cpu_seconds",
            "CPU time of the service's process (services on the monitor's host)",
            ["service", "instance"],
            r,
        )
        self.rss = Gauge(
            "visionmesh_process_resident_memory_bytes",
            "Resident memory of the service's process (services on the monitor's host)",
            ["service", "instance"],
            registry=r,
        )
        self.build = Gauge(
            "visionmesh_build_info", "Always 1: the monitor's visionmesh version", ["version"], registry=r
        )
        self.build.labels(package_version()).set(1)
        self._host = socket.gethostname()

    def watch_zones(self, read: Callable[[], dict]) -> None:
        """Expose the zone and line counts that ``read()`` returns (``ZoneSeries``)."""
        ZoneSeries(read, self.registry)

    def service_status(self, status, cameras: Container[str] | None = None) -> None:
        """Copy what a service's Status says: a detector's skipped frames per camera, and (on
        this host) its process's CPU and memory. ``cameras``: the cameras series may be kept for
        (a detector's total, camera '', always); None: any."""
        if status.service == "detector":
            counts = detector_counts(status.counters)
            for camera, n in skipped(counts).items():
                if cameras is None or camera == ALL_CAMERAS or camera in cameras:
                    self.skipped.labels(camera, status.service, status.instance).set(n)
            for quantity, by_camera in counts.items():
                for camera, n in by_camera.items():
                    if cameras is None or camera == ALL_CAMERAS or camera in cameras:
                        self.detector_frames[quantity].labels(camera, status.service, status.instance).set(n)
        if status.host == self._host.split(".")[0] or status.host == self._host:
            usage = process_usage(status.pid)
            if usage is not None:
                self.cpu.labels(status.service, status.instance).set(usage[0])
                self.rss.labels(status.service, status.instance).set(usage[1])

    def stage(self, camera: str, stage: str, latency_s: float, gap: int) -> None:
        """Count a message of ``stage`` from ``camera``, its latency, and ``gap`` frames newly missing
        before it."""
        self.frames.labels(camera, stage).inc()
        self.latency.labels(camera, stage).observe(max(latency_s, 0.0))
        if gap > 0:  # a late arrival can close a gap; a counter only goes up
            self.dropped.labels(camera, stage).inc(gap)

    def forget_camera(self, camera: str) -> None:
        """Drop every series of ``camera`` (its state was dropped: silent too long)."""
        for metric in (
            self.frames,
            self.dropped,
            self.latency,
            self.inference,
            self.active_tracks,
            self.unique,
            self.events,
        ):
            names = metric._labelnames  # prometheus_client keeps no public copy
            for labels in {
                tuple(s.labels.get(n, "") for n in names) for family in metric.collect() for s in family.samples
            }:
                if labels and labels[names.index("camera")] == camera:
                    metric.remove(*labels)
        for copied in (self.skipped, *self.detector_frames.values()):
            copied.remove_where("camera", camera)

    def forget_service(self, service: str, instance: str) -> None:
        """Drop every series of a service instance (its state was evicted)."""
        for gauge in (self.up, self.rss):
            with contextlib.suppress(KeyError):
                gauge.remove(service, instance)
        for copied in (self.restarts, self.decode_errors, self.cpu, self.skipped, *self.detector_frames.values()):
            copied.remove_where("instance", instance, service=service)

    def exposition(self) -> bytes:
        """Every metric in the Prometheus text format, for /metrics."""
        return generate_latest(self.registry)
