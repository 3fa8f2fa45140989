"""Topic tools in the spirit of ``ros2 topic``: list, echo, hz, stats, health."""

from __future__ import annotations

import functools
import itertools
import json
import queue
import statistics
import sys
import time

import msgspec
import zenoh

from services.monitor.table import stats_table
from services.tools.discover import (
    NotFound,
    pipeline_session,
    where,
    with_default_endpoint,
)
from shared import messages as m
from shared.keys import Keys
from shared.settings import CommonSettings, UsageError, add_flags, load


def _common(parser) -> None:
    add_flags(parser, CommonSettings, skip=("instance",))


def _settings(args) -> CommonSettings:
    return load(CommonSettings, "tools", args)


def _found(main):
    """Exit 1 with one line when no pipeline is where the tool looked."""

    @functools.wraps(main)
    def run(args) -> int:
        try:
            return main(args)
        except NotFound as exc:
            print(f"visionmesh {main.__name__.removesuffix('_main')}: {exc}", file=sys.stderr)
            return 1

    return run


def _full_key(key: str, prefix: str) -> str:
    """``cam0/detections`` is short for ``<prefix>/cam0/detections``."""
    return key if key.startswith((prefix + "/", "**")) else f"{prefix}/{key}"


HEADER_ENCODING = m.FrameHeader.WIRE_ENCODING
"""``<prefix>/<camera>/header``: a FrameHeader alone, which is no Message (the frames' attachment)."""


def _decode_any(sample: zenoh.Sample):
    if str(sample.encoding) == HEADER_ENCODING:
        header = m.decode_header(sample.payload)
        if header is None:
            raise m.DecodeError("not a FrameHeader")
        return header
    msg_type = m.type_for_encoding(str(sample.encoding))
    if msg_type is None:
        raise m.DecodeError(f"not a visionmesh message (encoding {sample.encoding})")
    return m.decode(sample.payload.to_bytes(), msg_type, str(sample.encoding))


def _ask(get, selector: str, timeout: float) -> list:
    """Replies to a query, asked again until some come: a session that just connected may not
    yet know of the queryables (or tokens) the router will tell it about."""
    deadline = time.monotonic() + timeout
    while True:
        replies = [r.ok for r in get(selector, timeout=min(1.0, timeout)) if r.ok]
        if replies or time.monotonic() >= deadline:
            return replies
        time.sleep(0.2)


def state_text(st: m.Status) -> str:
    """A service's state as the tools show it: a starting one says what it is doing."""
    if st.state == "starting":
        return f"starting: {st.info.get('starting') or 'not ready yet'}"
    return st.state


def service_statuses(session, keys: Keys, service: str, instance: str, timeout: float = 1.0):
    """``{(service, instance): Status}`` of the services that answer a stats query, starting
    ones included (they have no liveliness token until they are ready)."""
    out: dict[tuple[str, str], m.Status] = {}
    for reply in _ask(session.get, keys.stats(service, instance), timeout):
        try:
            st = m.decode(reply.payload.to_bytes(), m.Status, str(reply.encoding))
        except m.DecodeError:
            continue
        out[(st.service, st.instance)] = st
    return out


# -- list ------------------------------------------------------------------------------------------
def add_list_arguments(parser) -> None:
    _common(parser)
    parser.add_argument(
        "--duration", type=float, default=1.5, help="seconds to watch for active keys (default: %(default)s)"
    )
    parser.add_argument("-t", "--show-types", action="store_true", help="show each key's message type")


def _type_name(encoding: str) -> str:
    if encoding == HEADER_ENCODING:
        return "FrameHeader"
    msg_type = m.type_for_encoding(encoding)
    return msg_type.__name__ if msg_type is not None else encoding


@_found
def list_main(args) -> int:
    s = _settings(args)
    keys = Keys(s.prefix)
    with pipeline_session(s) as (session, _):
        seen: dict[str, int] = {}
        types: dict[str, str] = {}
        tokens: set[str] = set()

        def on_sample(sample):
            key = str(sample.key_expr)
            seen[key] = seen.get(key, 0) + 1
            types.setdefault(key, _type_name(str(sample.encoding)))

        def on_token(sample):
            (tokens.add if sample.kind == zenoh.SampleKind.PUT else tokens.discard)(str(sample.key_expr))

        # Watch for a while rather than ask once: right after connecting, a query can miss
        # tokens the router has not told us about yet.
        sub = session.declare_subscriber(f"{s.prefix}/**", on_sample)
        token_sub = session.liveliness().declare_subscriber(keys.liveliness("*", "*"), on_token, history=True)
        time.sleep(args.duration)
        sub.undeclare()
        token_sub.undeclare()
        print(f"{'service':<10}{'instance':<24}{'host':<20}{'state':<15}")
        statuses = service_statuses(session, keys, "*", "*")
        live = {keys.parse_service(token) for token in tokens}
        for service, instance in sorted(live | set(statuses)):
            st = statuses.get((service, instance))
            host, state = (st.host, state_text(st)) if st is not None else ("?", "live")
            print(f"{service:<10}{instance:<24}{host:<20}{state:<15}")
        print(f"\n{'active key':<48}{'msg/s':>8}" + ("  type" if args.show_types else ""))
        for key in sorted(k for k in seen if "/svc/" not in k):
            kind = f"  {types[key]}" if args.show_types else ""
            print(f"{key:<48}{seen[key] / args.duration:>8.1f}{kind}")
    return 0


# -- echo ------------------------------------------------------------------------------------------
def add_echo_arguments(parser) -> None:
    _common(parser)
    parser.add_argument("key", help="key expression, e.g. cam0/detections or 'vm/*/events'")
    parser.add_argument("--once", action="store_true", help="print one message and exit")
    parser.add_argument(
        "--count", type=int, default=0, help="exit after this many messages (0: never; default: %(default)s)"
    )
    parser.add_argument("--raw", action="store_true", help="print the MessagePack as is, untyped")
    parser.add_argument(
        "--format", choices=["json", "yaml"], default="json", help="output format (default: %(default)s)"
    )
    parser.add_argument("--full", action="store_true", help="do not summarise frame data")
    parser.add_argument(
        "--field",
        metavar="A.B",
        default="",
        help="print only this field of each message, e.g. boxes.0.label or seq (as ros2 topic echo --field)",
    )


NO_PUBLISHER_AFTER_S = 2.0
"""``echo`` says nobody publishes yet after this long, and keeps waiting."""


@_found
def echo_main(args) -> int:
    s = _settings(args)
    if args.format == "yaml":
        try:
            import yaml  # noqa: F401
        except ImportError:
            raise UsageError("--format yaml needs PyYAML (pip install pyyaml)") from None
    limit = 1 if args.once else args.count
    key = _full_key(args.key, s.prefix)
    with pipeline_session(s) as (session, _):
        sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(256))
        printed = 0
        waited_since = time.monotonic()
        try:
            while not limit or printed < limit:
                sample = sub.try_recv()
                if sample is None:
                    if not printed and waited_since and time.monotonic() - waited_since > NO_PUBLISHER_AFTER_S:
                        print(f"no publisher yet on {key} (still waiting)", file=sys.stderr, flush=True)
                        waited_since = 0.0
                    time.sleep(0.02)
                    continue
                try:
                    record = _echo_record(sample, args)
                except m.DecodeError as exc:
                    print(f"# {sample.key_expr}: {exc}", file=sys.stderr)
                    continue
                _print_record(field_of(record, args.field) if args.field else record, args.format)
                printed += 1
        finally:
            sub.undeclare()
    return 0


MAX_RAW_DEPTH = 64
"""``echo --raw`` prints untyped payloads this deep; deeper levels are elided, not recursed."""


def _echo_record(sample, args) -> dict:
    if args.raw:
        try:
            raw = msgspec.msgpack.decode(sample.payload.to_bytes())
        except (msgspec.DecodeError, RecursionError) as exc:  # msgspec stops at ~1000 levels
            raise m.DecodeError(f"not MessagePack: {exc}") from None
        return {
            "key": str(sample.key_expr),
            "encoding": str(sample.encoding),
            "payload": _summarise(raw, bytes_too=not args.full),
        }
    msg = _decode_any(sample)
    if isinstance(msg, m.FrameHeader):
        fields = {name: getattr(msg, name) for name in msg.__struct_fields__}
        return {"key": str(sample.key_expr), **fields, "type": "FrameHeader"}
    return {"key": str(sample.key_expr), **m.to_builtins(msg, summarize_data=not args.full)}


def field_of(record: dict, path: str):
    """The value at ``path`` (``boxes.0.label``: names and list indices) of an echoed message;
    UsageError naming the first step that is not there."""
    value: object = record
    for step in path.split("."):
        if isinstance(value, dict) and step in value:
            value = value[step]
        elif isinstance(value, list) and step.lstrip("-").isdigit() and -len(value) <= int(step) < len(value):
            value = value[int(step)]
        else:
            kind = record.get("type", "message")
            raise UsageError(f"--field {path}: {kind} on {record.get('key')} has no {step!r} there")
    return value


def _summarise(value, bytes_too: bool = True, depth: int = 0):
    """JSON-ready ``value``: bytes as their length (``bytes_too``) or repr, and nothing deeper
    than MAX_RAW_DEPTH levels, so a hostile payload cannot exhaust the stack."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        return f"<{len(value)} bytes>" if bytes_too else repr(bytes(value))
    if isinstance(value, (dict, list)) and depth >= MAX_RAW_DEPTH:
        return f"<nested deeper than {MAX_RAW_DEPTH} levels>"
    if isinstance(value, dict):
        return {str(k): _summarise(v, bytes_too, depth + 1) for k, v in value.items()}
    if isinstance(value, list):
        return [_summarise(v, bytes_too, depth + 1) for v in value]
    return value if isinstance(value, (str, int, float, bool, type(None))) else repr(value)


def _print_record(record: object, fmt: str) -> None:
    if fmt == "yaml":
        import yaml

        print(yaml.safe_dump(record, sort_keys=False).rstrip() + "\n---", flush=True)
    else:
        print(json.dumps(record, default=str), flush=True)


# -- hz ----------------------------------------------------------------------------------------------
def add_hz_arguments(parser) -> None:
    _common(parser)
    parser.add_argument("key", help="key expression, e.g. cam0/frame")
    parser.add_argument("--window", type=int, default=100, help="messages per statistics window (default: %(default)s)")
    parser.add_argument(
        "--duration", type=float, default=0.0, help="exit after this many seconds (0: never; default: %(default)s)"
    )


def _stamp_ns(sample) -> int | None:
    header = m.decode_header(sample.attachment)
    if header is not None:
        return header.stamp_ns
    try:
        return getattr(_decode_any(sample), "stamp_ns", None)
    except m.DecodeError:
        return None


@_found
def hz_main(args) -> int:
    s = _settings(args)
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    with pipeline_session(s) as (session, _):
        sub = session.declare_subscriber(_full_key(args.key, s.prefix), lambda smp: inbox.put((time.time_ns(), smp)))
        arrivals, sizes, latencies = [], [], []
        started = last_print = time.monotonic()
        try:
            while not args.duration or time.monotonic() - started < args.duration:
                try:
                    now_ns, sample = inbox.get(timeout=0.2)
                    arrivals.append(now_ns)
                    sizes.append(len(sample.payload))
                    stamp = _stamp_ns(sample)
                    if stamp:
                        latencies.append((now_ns - stamp) / 1e6)
                    del arrivals[: -args.window], sizes[: -args.window], latencies[: -args.window]
                except queue.Empty:
                    pass
                if time.monotonic() - last_print >= 1.0:
                    last_print = time.monotonic()
                    print(hz_line(arrivals, sizes, latencies), flush=True)
        finally:
            sub.undeclare()
    return 0


def hz_line(arrivals: list[int], sizes: list[int], latencies: list[float]) -> str:
    if len(arrivals) < 2:
        return "no new messages"
    periods = [(b - a) / 1e6 for a, b in itertools.pairwise(arrivals)]
    span_s = (arrivals[-1] - arrivals[0]) / 1e9
    rate = (len(arrivals) - 1) / span_s if span_s else 0.0
    line = (
        f"rate {rate:.2f} Hz  min {min(periods):.1f} ms  max {max(periods):.1f} ms"
        f"  jitter (std) {statistics.pstdev(periods):.2f} ms  bw {sum(sizes[1:]) / span_s / 1e6:.2f} MB/s"
        f"  window {len(arrivals)}"
    )
    if latencies:
        q = statistics.quantiles(latencies, n=100) if len(latencies) > 1 else [latencies[0]] * 99
        line += f"  latency p50 {q[49]:.1f} ms p95 {q[94]:.1f} ms"
    return line


# -- stats and health --------------------------------------------------------------------------------
def add_stats_arguments(parser) -> None:
    _common(parser)
    parser.add_argument("--json", action="store_true", help="print the JSON as the monitor sends it")


@_found
def stats_main(args) -> int:
    s = _settings(args)
    with pipeline_session(s) as (session, tokens):
        for reply in _ask(session.get, Keys(s.prefix).monitor_stats(), 3.0):
            stats = json.loads(reply.payload.to_string())
            print(json.dumps(stats, indent=2) if args.json else stats_table(stats))
            return 0
    services = sorted({Keys(s.prefix).parse_service(t)[0] for t in tokens})
    print(
        f"visionmesh stats: no monitor answered at {where(with_default_endpoint(s))}"
        f" (services found: {', '.join(services)}; start one with 'visionmesh monitor')",
        file=sys.stderr,
    )
    return 1


def add_health_arguments(parser) -> None:
    _common(parser)
    parser.add_argument("service", choices=["camera", "detector", "tracker", "monitor", "router"])
    parser.add_argument("instance", nargs="?", default="*", help="instance (default: any)")
    parser.add_argument(
        "--timeout", type=float, default=3.0, help="seconds to wait for an answer (default: %(default)s)"
    )


def health_main(args) -> int:
    """0: up; 1: down (the pipeline answers, this service does not) or not found (no pipeline
    where we looked), each said so."""
    s = _settings(args)
    keys = Keys(s.prefix)
    try:
        with pipeline_session(s, args.timeout) as (session, _):
            replies = _ask(session.liveliness().get, keys.liveliness(args.service, args.instance), args.timeout)
            live = [str(r.key_expr) for r in replies]
            starting = [] if live else _starting(session, keys, args.service, args.instance)
    except NotFound as exc:
        print(f"{args.service} not found: {exc}")
        return 1
    if live:
        print(f"{args.service} up: {', '.join(live)}")
    elif starting:  # not healthy yet, but not down either
        print(f"{args.service} {'; '.join(starting)}")
    else:
        print(f"{args.service} down (the pipeline answers, it does not)")
    return 0 if live else 1


def _starting(session, keys: Keys, service: str, instance: str) -> list[str]:
    statuses = service_statuses(session, keys, service, instance)
    return [f"{state_text(st)} ({st.instance})" for st in statuses.values() if st.state == "starting"]
