"""The monitor's HTTP side (aiohttp, in its own thread): live page, JSON, Prometheus, health.

Every request goes through one validation boundary (``check_request``, in one middleware):
it answers only requests whose ``Host`` is a loopback name, an IP address, the address it is
bound to, this host's name or one of ``allowed_hosts`` (``*``: any): a web page elsewhere that
rebinds its own DNS name to 127.0.0.1 gets 421, not the stats. Only ``GET``/``HEAD`` of a known
route with a valid camera name (and clip name) and a URL of at most ``MAX_URL`` characters gets further. A
malformed request (a huge header) gets aiohttp's 400 and one rate-limited log line, never a
traceback. Each refusal is counted as ``rejected.http.<reason>``.
"""

from __future__ import annotations

import asyncio
import base64
import errno
import ipaddress
import json
import logging
import socket
import threading
from pathlib import Path
from typing import Protocol

from aiohttp import web

from services.monitor.clips import ClipLinks, check_clip_name
from services.monitor.metrics import CONTENT_TYPE_LATEST
from shared.keys import check_name
from shared.service import RateLimitedLog

PAGE = Path(__file__).with_name("page.html")
LOOPBACK_NAMES = frozenset({"localhost", "localhost.localdomain", "ip6-localhost"})
log = logging.getLogger("visionmesh.monitor.http")
_bad_requests = RateLimitedLog(log)
MAX_URL = 2048
"""Longest path and query answered (the page's own URLs are far shorter)."""
METHODS = frozenset({"GET", "HEAD"})


def count_rejected(counters: dict, reason: str) -> None:
    """One refused request: ``rejected.http.<reason>`` in the monitor's Status."""
    key = f"rejected.http.{reason}"
    counters[key] = counters.get(key, 0) + 1


def check_request(
    method: str,
    path_qs: str,
    host: str | None,
    allowed: frozenset[str],
    routed: bool,
    camera: str | None,
    clip: str | None = None,
) -> tuple[int, str, str] | None:
    """Why a request is refused, as (status, reason, text), or None to answer it. ``routed``:
    it names a route the server has; ``camera``: the camera the route names, if any; ``clip``:
    the clip file name ``/clips/<name>`` names, if any (a clip's name, no path)."""
    if not host_allowed(host, allowed):
        return 421, "bad_host", "unknown Host\n"
    if method not in METHODS:
        return 405, "bad_method", "only GET\n"
    if len(path_qs) > MAX_URL:
        return 414, "too_long", "URL too long\n"
    if not routed:
        return 404, "not_found", "no such page\n"
    if camera is not None:
        try:
            check_name(camera, "camera")
        except ValueError:
            return 400, "bad_camera", "invalid camera name\n"
    if clip is not None and not check_clip_name(clip):
        return 400, "bad_clip", "invalid clip name\n"
    return None


def host_name(header: str) -> str:
    """The name in a Host header, without port, brackets, case or a trailing dot."""
    name = header.strip().lower()
    if name.startswith("["):
        return name[1:].partition("]")[0]
    if name.count(":") == 1:
        name = name.partition(":")[0]
    return name.rstrip(".")


def host_allowed(header: str | None, allowed: frozenset[str]) -> bool:
    """Whether a request with this Host header may be answered (the DNS-rebinding guard):
    any with ``*``, an IP address, a loopback name, or a name in ``allowed``."""
    if "*" in allowed:
        return True
    if not header:
        return False
    name = host_name(header)
    try:
        ipaddress.ip_address(name)
        return True  # an address literal: no DNS name that could have been rebound
    except ValueError:
        return name in LOOPBACK_NAMES or name in allowed


class _OneLine(logging.Filter):
    """aiohttp logs a traceback for every request its parser rejects: say it in one line."""

    def __init__(self, counters):
        super().__init__()
        self.counters = counters

    def filter(self, record: logging.LogRecord) -> bool:
        if record.exc_info and record.exc_info[1] is not None:
            self.counters["http_bad_requests"] = self.counters.get("http_bad_requests", 0) + 1
            count_rejected(self.counters, "malformed")
            exc = record.exc_info[1]
            text = " ".join(str(exc).split())[:160]
            _bad_requests.warning("bad", f"bad HTTP request ({type(exc).__name__}): {text}")
            return False
        return True


class WebSource(Protocol):
    """What the web server serves. A source may also have ``health() -> list[str]`` (the
    reasons /healthz is 503; none: always 200) and ``metrics`` (with ``exposition() -> bytes``)."""

    def snapshot(self) -> dict: ...

    def recent_events(self) -> list: ...

    def latest_jpeg(self, camera_id: str) -> bytes | None: ...


class WebServer:
    """Serves ``source`` (a ``WebSource``); refused requests are counted in ``counters``
    (``http_bad_host``, ``http_bad_requests``): by default the source's ``svc.counters``."""

    def __init__(self, source: WebSource, host: str, port: int, allowed_hosts=(), counters: dict | None = None):
        self.monitor = source
        self.host, self.port = host, port
        self.moved_from: int | None = None
        names = {host_name(h) for h in allowed_hosts} | {host_name(host)}
        names |= {socket.gethostname().lower(), socket.getfqdn().lower()}
        self.allowed_hosts = frozenset(n for n in names if n)
        if counters is None:
            svc = getattr(source, "svc", None)
            counters = svc.counters if svc is not None else {}
        self.counters = counters
        self._one_line = _OneLine(self.counters)
        self._loop = asyncio.new_event_loop()
        self._runner: web.AppRunner | None = None
        self._thread = threading.Thread(target=self._loop.run_forever, name="http", daemon=True)

    @web.middleware
    async def validate(self, request: web.Request, handler):
        """The one validation boundary every request passes (``check_request``)."""
        routed = request.match_info.http_exception is None
        refused = check_request(
            request.method,
            request.path_qs,
            request.headers.get("Host"),
            self.allowed_hosts,
            routed,
            request.match_info.get("camera") if routed else None,
            request.match_info.get("clip") if routed else None,
        )
        if refused is None:
            return await handler(request)
        status, reason, text = refused
        count_rejected(self.counters, reason)
        if reason == "bad_host":
            self.counters["http_bad_host"] = self.counters.get("http_bad_host", 0) + 1
            _bad_requests.warning(
                "host",
                f"refused HTTP request for Host {request.headers.get('Host', '')[:80]!r}"
                " (add it to --allowed-hosts if it is yours)",
            )
        elif reason != "not_found":  # a browser's /favicon.ico is counted, not worth a log line
            _bad_requests.warning(reason, f"refused HTTP request ({reason}): {request.method} {request.path[:80]!r}")
        return web.Response(status=status, text=text)

    def app(self) -> web.Application:
        app = web.Application(middlewares=[self.validate])
        app.router.add_get("/", self.page)
        app.router.add_get("/healthz", self.healthz)
        app.router.add_get("/metrics", self.metrics)
        app.router.add_get("/api/stats", self.stats)
        app.router.add_get("/api/events", self.events)
        app.router.add_get("/api/zones", self.zones)
        app.router.add_get("/api/frame/{camera}.jpg", self.frame)
        app.router.add_get("/clips/{clip}", self.clip)
        return app

    def _bind(self) -> socket.socket:
        """The listening socket: on the port asked for, or on a free one if that is taken
        (``moved_from`` then says which was asked for)."""
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.host, self.port))
        except OSError as exc:
            if exc.errno != errno.EADDRINUSE or self.port == 0:
                sock.close()
                raise
            sock.bind((self.host, 0))
            self.moved_from = self.port
        self.port = sock.getsockname()[1]
        sock.listen(128)
        sock.setblocking(False)
        return sock

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{'127.0.0.1' if self.host in ('0.0.0.0', '') else host}:{self.port}/"

    def start(self) -> None:
        """Bind now, so a bad address fails at start with a clear error; a taken port falls
        back to a free one (``moved_from``, ``url``)."""
        logging.getLogger("aiohttp.server").addFilter(self._one_line)
        sock = self._bind()

        async def setup():
            self._runner = web.AppRunner(self.app(), access_log=None)
            await self._runner.setup()
            site = web.SockSite(self._runner, sock)
            await site.start()

        self._thread.start()
        asyncio.run_coroutine_threadsafe(setup(), self._loop).result(timeout=10)

    def stop(self) -> None:
        logging.getLogger("aiohttp.server").removeFilter(self._one_line)
        if self._runner is not None:
            asyncio.run_coroutine_threadsafe(self._runner.cleanup(), self._loop).result(timeout=5)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=5)

    async def page(self, _request) -> web.Response:
        return web.Response(text=PAGE.read_text(), content_type="text/html")

    async def healthz(self, _request) -> web.Response:
        """200 ok, or 503 with the reasons: a stage down or stalled (services/monitor/health.py)."""
        health = getattr(self.monitor, "health", None)
        reasons = health() if health is not None else []
        if reasons:
            return web.json_response({"status": "unhealthy", "reasons": reasons}, status=503)
        return web.json_response({"status": "ok"})

    async def metrics(self, _request) -> web.Response:
        metrics = getattr(self.monitor, "metrics", None)
        body = metrics.exposition() if metrics is not None else b""
        return web.Response(body=body, headers={"Content-Type": CONTENT_TYPE_LATEST})

    async def stats(self, _request) -> web.Response:
        return web.Response(text=json.dumps(self.monitor.snapshot()), content_type="application/json")

    async def zones(self, _request) -> web.Response:
        """Each zone's and line's shape with its counts (``ZoneCounts.geometry``)."""
        geometry = getattr(self.monitor, "zone_geometry", None)
        return web.json_response(geometry() if geometry is not None else {"zones": [], "lines": []})

    async def events(self, _request) -> web.Response:
        clips = getattr(self.monitor, "clips", None)
        out = []
        for ev in self.monitor.recent_events():
            record = {
                k: getattr(ev, k)
                for k in (
                    "camera_id",
                    "kind",
                    "track_id",
                    "label",
                    "best_score",
                    "frames_seen",
                    "first_seen_ns",
                    "last_seen_ns",
                    "event_id",
                )
            }
            record["thumbnail"] = base64.b64encode(ev.thumbnail_jpeg).decode() if ev.thumbnail_jpeg else ""
            record["clip"] = clips.existing_link(ev) if clips is not None else ""
            out.append(record)
        return web.json_response(out)

    async def clip(self, request) -> web.Response | web.FileResponse:
        """A clip of the ``--clips`` folder: only a plain file in it (its name passed the boundary)."""
        clips = getattr(self.monitor, "clips", None)
        name = request.match_info["clip"]
        path = clips.file(name) if clips is not None else None
        if path is None:
            count_rejected(self.counters, "no_clip")
            raise web.HTTPNotFound(text="no such clip\n")
        return web.FileResponse(path, headers={"Content-Type": ClipLinks.content_type(name)})

    async def frame(self, request) -> web.Response:
        jpeg = self.monitor.latest_jpeg(request.match_info["camera"])
        if jpeg is None:
            raise web.HTTPNotFound(text="no frame yet")
        return web.Response(body=jpeg, content_type="image/jpeg", headers={"Cache-Control": "no-store"})
