"""The monitor's settings (``visionmesh monitor --help``) and its ``--http`` address."""

from __future__ import annotations

from typing import Annotated, Literal

from msgspec import Meta

from services.zones.spec import LineSpec, ZoneSpec
from shared.settings import CommonSettings, UsageError


class MonitorSettings(CommonSettings, kw_only=True, forbid_unknown_fields=True):
    http: Annotated[str, Meta(description="web view, /metrics, /api/stats and /healthz at HOST:PORT ('' for none)")] = (
        "127.0.0.1:8080"
    )
    window_s: Annotated[float, Meta(description="sliding window for rates and latency percentiles", gt=0)] = 10.0
    view_fps: Annotated[float, Meta(description="rate of the annotated web view", gt=0, le=30)] = 5.0
    events_log: Annotated[str, Meta(description="JSON Lines events log, rotated ('' for none)")] = ""
    events_log_max_mb: Annotated[float, Meta(description="rotate the events log at this size", gt=0)] = 10.0
    recent_events: Annotated[int, Meta(description="events kept for the web view", ge=1)] = 100
    summary_json: Annotated[str, Meta(description="write the end-of-run summary here")] = ""
    exit_at_end: Annotated[bool, Meta(description="exit once every finite camera's run is summarised")] = False
    end_timeout_s: Annotated[
        float, Meta(description="after end of stream, wait this long at most for the last tracks", gt=0)
    ] = 30.0
    dashboard: Annotated[
        bool | None, Meta(description="terminal dashboard (default: on a TTY; else periodic log lines)")
    ] = None
    stats_log_s: Annotated[
        float, Meta(description="period of the stats log lines when there is no dashboard (0: none)", ge=0)
    ] = 5.0
    # Bounds: what hostile but valid traffic can make the monitor keep; what is cut is counted.
    max_cameras: Annotated[
        int, Meta(description="cameras tracked at once; more are refused (cameras_refused)", ge=1)
    ] = 64
    camera_ttl_s: Annotated[
        float, Meta(description="a camera silent this long is forgotten (not before its run's summary)", gt=0)
    ] = 60.0
    max_services: Annotated[int, Meta(description="service instances tracked at once (services_refused)", ge=1)] = 256
    max_labels: Annotated[
        int, Meta(description="distinct labels in /metrics and /api/stats; the rest are 'other'", ge=1)
    ] = 200
    recent_events_mb: Annotated[float, Meta(description="thumbnail bytes kept with the recent events", gt=0)] = 8.0
    max_thumbnail_kb: Annotated[
        float, Meta(description="a larger event thumbnail is not kept (thumbnails_dropped)", gt=0)
    ] = 256.0
    allowed_hosts: Annotated[
        list[str],
        Meta(
            description="Host header names the web server answers besides loopback names, IP"
            " addresses, its own address and host name (DNS-rebinding guard; '*': any)"
        ),
    ] = []  # noqa: RUF012
    clips: Annotated[
        str, Meta(description="serve the clips folder of 'visionmesh record --clips' at /clips/ ('' for none)")
    ] = ""
    clip_format: Annotated[
        Literal["mcap", "mp4"], Meta(description="the format of those clips ('record --clip-format'), for the links")
    ] = "mcap"
    # The settings file's top-level [[zones]] and [[lines]] (services/zones/spec.py), for drawing
    # them over the view with their counts; the tracker counts them.
    zones: Annotated[list[ZoneSpec], Meta(description="zones to draw and count ([[zones]])")] = []  # noqa: RUF012
    lines: Annotated[list[LineSpec], Meta(description="lines to draw and count ([[lines]])")] = []  # noqa: RUF012


ZONE_FIELDS = ("zones", "lines")
"""Settings that are tables of the settings file, never flags."""


def check_zones(s: MonitorSettings) -> None:
    """Each zone and line checked as the tracker checks them (UsageError, exit 2), and no name
    given twice."""
    names = [z.name for z in s.zones] + [line.name for line in s.lines]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise UsageError(f"invalid zone settings: the name {twice[0]!r} is used twice")
    for zone in s.zones:
        zone.check()
    for line in s.lines:
        line.check()


def parse_http(address: str) -> tuple[str, int]:
    """``--http`` as (host, port), an empty host meaning every interface; UsageError if malformed."""
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise UsageError(f"invalid setting http: {address!r}, expected HOST:PORT")
    return host.strip("[]") or "0.0.0.0", int(port)
