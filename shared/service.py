"""What every service process shares: its identity, counters, readiness, heartbeat and stats.

A service is ready (its liveliness token exists) only once ``ready()`` is called: model loaded,
source opened. The Status heartbeat goes out about once a second, and the same Status answers
a query on the stats key, so ``visionmesh list/stats`` and the monitor need nothing else.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import signal
import socket
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from typing import cast

import zenoh

from shared import messages as m
from shared.keys import Keys, check_name
from shared.settings import CommonSettings, UsageError
from shared.zsession import query_parameters

log = logging.getLogger("visionmesh")
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")
"""Control characters, which the schema refuses in Status.info (an error text's newlines)."""


def serve(settings: CommonSettings, make) -> int:
    """Open the session, build the service with ``make(session)``, run it, always close both.

    The service object has ``svc`` (a Service), ``run() -> int`` and ``close()``.
    """
    from shared.zsession import open_session

    with open_session(settings) as session:
        service = make(session)
        service.svc.install_signal_handlers()
        try:
            return service.run()
        finally:
            service.close()


def setup_logging(level: str) -> None:
    logging.basicConfig(level=level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")


def default_instance(kind: str) -> str:
    host = socket.gethostname().split(".")[0] or "host"
    return f"{kind}-{host}-{os.getpid()}"


def about_frame(frame: m.Frame) -> dict:
    """The fields a result about ``frame`` copies from it (Detections, Motion): its camera run,
    seq and stamp, and the image size that the result's boxes are in."""
    return {
        "camera_id": frame.camera_id,
        "seq": frame.seq,
        "stamp_ns": frame.stamp_ns,
        "stream": frame.stream,
        "width": frame.width,
        "height": frame.height,
    }


def declare_publisher(
    session: zenoh.Session, key: str, msg_type: type[m.Message], *, lossless: bool = False, express: bool = False
) -> zenoh.Publisher:
    """A publisher for ``msg_type``: lossless streams block rather than drop, live ones drop
    rather than queue, and the encoding names the message and its version.

    Live streams are also express: sent at once instead of waiting to be batched with the
    next message, since a live consumer wants the newest message soonest (about 1 ms less
    from a frame's put to the detector in an A/B run of the live pipeline on 2 cores)."""
    return session.declare_publisher(
        key,
        encoding=zenoh.Encoding(msg_type.wire_encoding()),
        express=express or not lossless,
        reliability=zenoh.Reliability.RELIABLE,
        congestion_control=zenoh.CongestionControl.BLOCK if lossless else zenoh.CongestionControl.DROP,
    )


FATAL = (KeyboardInterrupt, SystemExit, GeneratorExit)
"""What a guard lets through: everything else, a Rust panic included, is logged and counted."""
EXIT_WORKER_DIED = 70
"""Exit status of a process whose worker could not carry on: the supervisor restarts it."""


def is_panic(exc: BaseException) -> bool:
    """A Rust panic inside zenoh: pyo3's PanicException derives from BaseException, not
    Exception, and its module (pyo3_runtime) exists only once a panic happened."""
    return type(exc).__name__ == "PanicException"


_MAX_COUNT = 2**63 - 1
"""The largest count a Status carries (MessagePack's int64): a counter past it is clamped, so
the Status, heartbeat and stats reply, is always encodable."""


def _capped(entries: dict, n: int) -> dict:
    """The first ``n`` entries whose names the schema accepts: a Status we send is never refused."""
    out: dict = {}
    for key, value in list(entries.items()):
        if len(out) >= n:
            break
        if len(key) <= 256 and not _CONTROL.search(key):
            out[key] = max(-_MAX_COUNT, min(value, _MAX_COUNT)) if isinstance(value, int) else value
    return out


class RateLimitedLog:
    """At most one line per ``interval_s`` per key; the lines held back are counted in the next."""

    def __init__(self, logger: logging.Logger, interval_s: float = 5.0):
        self._logger = logger
        self._interval = interval_s
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = defaultdict(int)
        self._lock = threading.Lock()

    def warning(self, key: str, message: str) -> None:
        now = time.monotonic()
        with self._lock:
            if now - self._last.get(key, -1e9) < self._interval:
                self._held[key] += 1
                return
            self._last[key] = now
            held = self._held.pop(key, 0)
        suffix = f" ({held} more since last report)" if held else ""
        self._logger.warning("%s%s", message, suffix)


class Service:
    """Identity, counters and the status plumbing of one service process."""

    def __init__(self, session: zenoh.Session, kind: str, settings: CommonSettings, on_reset=None):
        """``on_reset()``: called (from a Zenoh thread) for a stats query with ``?reset``."""
        self._on_reset = on_reset
        self.session = session
        self.kind = kind
        self.settings = settings
        self.keys = Keys(settings.prefix)
        self.instance = settings.instance or default_instance(kind)
        try:  # it is a key chunk and every message's identity: the schema rejects other names
            check_name(self.instance, "instance")
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        self.log = logging.getLogger(f"visionmesh.{kind}")
        self.warn = RateLimitedLog(self.log)
        self.max_payload = int(settings.max_payload_mb * 1024 * 1024)
        self.state: m.ServiceState = "starting"
        self.counters: dict[str, int] = defaultdict(int)
        self.gauges: dict[str, float] = {}
        self.info: dict[str, str] = {}
        self.started_ns = time.time_ns()
        self.stop_event = threading.Event()
        self._token: zenoh.LivelinessToken | None = None
        self._status_pub = session.declare_publisher(
            self.keys.status(kind, self.instance), encoding=zenoh.Encoding(m.Status.wire_encoding())
        )
        self._stats_queryable = session.declare_queryable(self.keys.stats(kind, self.instance), self._on_stats_query)
        self._heartbeat = threading.Thread(target=self._heartbeat_loop, name="heartbeat", daemon=True)
        self._heartbeat.start()

    # -- lifecycle ---------------------------------------------------------------------------
    def ready(self) -> None:
        self.state = "ready"
        if self._token is None:
            self._token = self.session.liveliness().declare_token(self.keys.liveliness(self.kind, self.instance))
        self.publish_status()
        self.log.info("%s %s ready", self.kind, self.instance)

    def install_signal_handlers(self) -> None:
        def stop(signum, _frame):
            # No lock in a signal handler: the main thread may hold the Event's own lock (a
            # second signal inside the first one's set(), or inside close()). A thread sets it.
            if not self.stop_event.is_set():
                threading.Thread(target=self.stop_event.set, name="stop", daemon=True).start()

        signal.signal(signal.SIGTERM, stop)
        signal.signal(signal.SIGINT, stop)

    def close(self) -> None:
        self.stop_event.set()
        if self.state not in ("end_of_stream", "error"):
            self.state = "stopping"
        self.publish_status()
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        self._heartbeat.join(timeout=2)

    # -- guards: no thread dies silently -----------------------------------------------------
    @contextlib.contextmanager
    def guard(self, what: str):
        """``with svc.guard("publish"): pub.put(...)``: an exception or a zenoh panic is counted
        as ``<what>_errors``, logged (rate-limited) and swallowed; Ctrl-C and exits pass."""
        try:
            yield
        except FATAL:
            raise
        except BaseException as exc:  # noqa: BLE001  (PanicException is a BaseException)
            self.counters[f"{what}_errors"] += 1
            if is_panic(exc):
                self.counters["panics"] += 1
            self.info["last_error"] = f"{what}: {exc!r}"[:200]
            self.warn.warning(f"guard:{what}", f"{what} failed: {exc!r}")

    def worker(self, name: str, step: Callable[[], object], *, max_failures: int = 20) -> threading.Thread:
        """Run ``step()`` over and over in a daemon thread named ``name`` until the service stops:
        the one way a service runs a worker thread, with one failure policy.

        Failure policy:

        * each call is guarded (``guard(name)``): an exception, a zenoh panic included, is
          counted as ``counters["<name>_errors"]``, logged at a limited rate, and the next call
          follows (one bad frame does not end a worker);
        * ``max_failures`` failed calls in a row mean the worker cannot carry on: ``fatal()``
          logs why, sets ``state = "error"`` and ``info["error"]``, publishes that Status and
          exits the process with status 70 (``EXIT_WORKER_DIED``) so that the supervisor
          restarts it; a heartbeat never outlives its worker. ``max_failures=1``: the first
          failure is fatal (a thread whose state is lost when a call fails);
        * Ctrl-C and ``SystemExit`` pass through (``FATAL``).

        Writing a step: it does one unit of work and returns, and it waits only with a timeout
        (``queue.get(timeout=0.05)``, ``stop_event.wait(0.25)``), so the thread sees
        ``stop_event`` soon after ``close()``. State kept from one call to the next lives in
        the object the step is a method of. Expected per-item failures (a malformed frame)
        are better counted by the step itself under their own name.

        Adopting it in a service: replace ``threading.Thread(target=loop)``, where ``loop`` is
        ``while not stop_event.is_set(): body()``, by ``svc.worker("name", body)``, and join the
        thread it returns after ``stop_event`` is set (``thread.join(timeout=2)``)."""

        def run() -> None:
            failures = 0
            while not self.stop_event.is_set():
                before = self.counters.get(f"{name}_errors", 0)
                with self.guard(name):
                    step()
                failures = failures + 1 if self.counters.get(f"{name}_errors", 0) > before else 0
                if failures >= max_failures:
                    self.fatal(f"worker {name} failed {failures} times in a row: {self.info.get('last_error', '')}")

        thread = threading.Thread(target=run, name=name, daemon=True)
        thread.start()
        return thread

    def fatal(self, reason: str) -> None:
        """Say why, try to publish an ``error`` status (``info["error"]``: the reason), and exit
        the process at once with status 70 for the supervisor."""
        self.log.error("%s: exiting so that the supervisor restarts this %s", reason, self.kind)
        self.state = "error"
        self.info["error"] = reason
        self.info["last_error"] = reason
        with contextlib.suppress(BaseException):
            self._status_pub.put(m.encode(self.status()))
        logging.shutdown()
        os._exit(EXIT_WORKER_DIED)

    # -- transport -------------------------------------------------------------------------
    def publisher(self, key: str, msg_type: type[m.Message], *, lossless: bool = False, express: bool = False):
        return declare_publisher(self.session, key, msg_type, lossless=lossless, express=express)

    # -- decoding ----------------------------------------------------------------------------
    def decode(self, sample: zenoh.Sample, expected: type[m.Message]):
        """The message in ``sample``, or None after counting and (rate-limited) logging why."""
        try:
            payload = sample.payload
            if len(payload) > self.max_payload:  # before copying or decoding anything
                raise m.DecodeError(f"payload of {len(payload)} bytes is over the {self.max_payload}-byte limit")
            return m.decode(payload.to_bytes(), expected, str(sample.encoding), self.max_payload)
        except m.DecodeError as exc:
            self.counters["decode_errors"] += 1
            self.warn.warning(f"decode:{sample.key_expr}", f"rejected message on {sample.key_expr}: {exc}")
            return None

    # -- status ------------------------------------------------------------------------------
    def status(self) -> m.Status:
        return m.Status(
            service=cast(m.ServiceKind, self.kind),  # the schema refuses another kind on encode
            instance=self.instance,
            host=socket.gethostname(),
            pid=os.getpid(),
            state=self.state,
            started_ns=self.started_ns,
            stamp_ns=time.time_ns(),
            counters=_capped(self.counters, m.MAX_STATUS_ENTRIES),
            gauges=_capped(self.gauges, m.MAX_STATUS_ENTRIES),
            info={
                k: _CONTROL.sub(" ", v)[: m.MAX_INFO_CHARS] for k, v in _capped(self.info, m.MAX_INFO_ENTRIES).items()
            },
        )

    def publish_status(self) -> None:
        try:
            self._status_pub.put(m.encode(self.status()))
        except FATAL:
            raise
        except BaseException as exc:  # noqa: BLE001  a closing session (or a panic) must not kill us
            self.counters["status_errors"] += 1
            self.log.debug("status not published: %r", exc)

    def _on_stats_query(self, query: zenoh.Query) -> None:
        if "reset" in query_parameters(query):
            if self._on_reset is not None:
                self._on_reset()
        # Our own key: replies to a wildcard query under its key would be merged into one.
        query.reply(
            self.keys.stats(self.kind, self.instance),
            m.encode(self.status()),
            encoding=zenoh.Encoding(m.Status.wire_encoding()),
        )

    def _heartbeat_loop(self) -> None:
        # publish_status swallows what one beat may meet; anything else ends the process, so
        # that no service without a heartbeat stays up (the supervisor restarts it).
        try:
            while not self.stop_event.wait(1.0):
                self.publish_status()
        except BaseException as exc:  # noqa: BLE001
            if not self.stop_event.is_set():
                self.fatal(f"heartbeat stopped: {exc!r}")
