"""The one place that turns settings into a Zenoh config and opens the session.

Flag names follow zenoh-python's examples (-e/--connect, -l/--listen, -m/--mode, -c/--config,
--no-multicast-scouting, --cfg KEY:VALUE). Shared memory stays on (zenoh's default), since
frames between processes on one host go through it; ``--no-shm`` exists for measuring.

Closed by default: a default zenoh peer listens on ``tcp/[::]:0`` (every interface) and joins
multicast scouting, so a stranger's default session on the LAN finds it. Ours listens on
loopback and scouts nothing unless asked (``--listen``, ``--public``, ``--multicast-scouting``
or a ``--config`` file). Zenoh peers talk to each other directly (a router does not relay
between peers), so a peer that connects to another host also listens on the one local address
that reaches it, and nowhere else.
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import logging
import re
import socket
from collections.abc import Sequence
from typing import Literal

import zenoh

from shared.settings import CommonSettings, UsageError

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream|unixpipe|serial)/\S+$")
_HOST_PORT = re.compile(r"^(\[[0-9a-fA-F:]+\]|[^:\s/\[\]]+):(\d{1,5})$")


def check_endpoint(endpoint: str) -> str:
    """Reject what zenoh would only reject later with a long message."""
    locator = endpoint.split("#", 1)[0].split("?", 1)[0]
    if not _ENDPOINT.match(locator):
        raise UsageError(f"bad endpoint {endpoint!r}: expected PROTO/HOST:PORT, e.g. tcp/127.0.0.1:7447")
    proto, _, address = locator.partition("/")
    if proto in ("tcp", "udp", "tls", "quic", "ws"):
        match = _HOST_PORT.match(address)
        if not match or not 0 <= int(match.group(2)) <= 65535:
            raise UsageError(f"bad endpoint {endpoint!r}: expected {proto}/HOST:PORT with a port 0-65535")
    return endpoint


def closed_listen(connect: list[str]) -> list[str]:
    """A peer's default listeners: loopback, plus for each endpoint on another host the local
    address the kernel would use to reach it (so that peers there can connect back)."""
    listen = ["tcp/127.0.0.1:0"]
    for endpoint in connect:
        address = _local_address_towards(endpoint)
        if address is not None:
            entry = f"tcp/[{address}]:0" if ":" in address else f"tcp/{address}:0"
            if entry not in listen:
                listen.append(entry)
    return listen


def _local_address_towards(endpoint: str) -> str | None:
    locator = endpoint.split("#", 1)[0].split("?", 1)[0]
    proto, _, address = locator.partition("/")
    match = _HOST_PORT.match(address)
    if proto not in ("tcp", "tls", "quic", "ws", "udp") or not match:
        return None
    host, port = match.group(1).strip("[]"), int(match.group(2))
    try:
        family, _, _, _, target = socket.getaddrinfo(host, port, proto=socket.IPPROTO_TCP)[0]
        if ipaddress.ip_address(target[0]).is_loopback:
            return None
        with socket.socket(family, socket.SOCK_DGRAM) as probe:
            probe.connect(target)  # UDP connect sends nothing: it only picks the route
            local = probe.getsockname()[0]
    except (OSError, ValueError) as exc:
        logging.getLogger("visionmesh").warning(
            "cannot resolve %s now (%s): listening on loopback only, so peers on other hosts cannot"
            " link to this one; give -l to choose",
            host,
            exc,
        )
        return None
    return None if ipaddress.ip_address(local).is_loopback else local


def build_config(s: CommonSettings) -> zenoh.Config:
    if s.config:
        try:
            conf = zenoh.Config.from_file(s.config)
        except Exception as exc:  # noqa: BLE001  zenoh raises ZError with a multi-line text
            raise UsageError(f"bad Zenoh config file {s.config}: {zenoh_error_text(exc)}") from None
    else:
        conf = zenoh.Config()

    def insert(key: str, value) -> None:
        try:
            conf.insert_json5(key, json.dumps(value))
        except Exception as exc:  # noqa: BLE001  whatever zenoh says, the user gets one line
            raise UsageError(f"bad Zenoh config {key}={value!r}: {zenoh_error_text(exc)}") from None

    insert("mode", s.zenoh_mode)
    if s.connect:
        insert("connect/endpoints", [check_endpoint(e) for e in s.connect])
    if s.listen:
        insert("listen/endpoints", [check_endpoint(e) for e in s.listen])
    elif s.zenoh_mode == "peer" and not (s.public or s.config):
        insert("listen/endpoints", closed_listen(s.connect))
    if s.multicast_scouting is not None:
        insert("scouting/multicast/enabled", s.multicast_scouting)
    elif not (s.public or s.config):
        insert("scouting/multicast/enabled", False)
    if not s.shm:
        insert("transport/shared_memory/enabled", False)
    tls = _tls_config(s)
    if tls:
        insert("transport/link/tls", tls)
        if not s.listen and not s.config:
            # Zenoh's default peer listener is plain tcp/[::]:0: links through it skip TLS.
            insert("listen/endpoints", [])
    for entry in s.cfg:
        key, sep, value = entry.partition(":")
        if not sep or not key:
            raise UsageError(f"bad --cfg {entry!r}: expected KEY:VALUE")
        insert_cfg(conf, key, value)
    return conf


def closed_config(
    *,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    mode: Literal["peer", "client", "router"] = "peer",
    shm: bool = True,
    cfg: Sequence[str] = (),
) -> zenoh.Config:
    """The config of ``-m MODE -l LISTEN -e CONNECT --no-multicast-scouting [--no-shm] --cfg ...``:
    for the sessions that the launcher, bench and tests open themselves, so that they are built
    as a service builds its own. A peer given no ``listen`` listens on loopback (closed_listen)."""
    settings = CommonSettings(
        zenoh_mode=mode,
        listen=list(listen),
        connect=list(connect),
        multicast_scouting=False,
        shm=shm,
        cfg=list(cfg),
    )
    return build_config(settings)


_BARE_WORD = re.compile(r"[\w.+@~/-]+")


def insert_cfg(conf: zenoh.Config, key: str, text: str) -> None:
    """Insert ``--cfg KEY:VALUE``: VALUE is JSON5, handed to zenoh as zenoh-python's examples do
    (``transport/link/tx:{lease: 5000}``). A bare word zenoh refuses is taken as a string, so
    ``mode:client`` works unquoted. Anything else zenoh refuses is a one-line UsageError."""
    try:
        conf.insert_json5(key, text)
        return
    except Exception as exc:  # noqa: BLE001  zenoh raises ZError with a multi-line text
        error = exc
    if _BARE_WORD.fullmatch(text):
        try:
            conf.insert_json5(key, json.dumps(text))
            return
        except Exception as exc:  # noqa: BLE001
            error = exc
    raise UsageError(f"bad Zenoh config {key}={text}: {zenoh_error_text(error)}") from None


def _tls_config(s: CommonSettings) -> dict:
    """TLS link settings; with a certificate and key given, peers must present theirs too."""
    tls: dict = {}
    if s.tls_root_ca:
        tls["root_ca_certificate"] = s.tls_root_ca
    if bool(s.tls_cert) != bool(s.tls_key):
        raise UsageError("TLS needs both --tls-cert and --tls-key")
    if s.tls_cert:
        tls.update(
            listen_certificate=s.tls_cert,
            listen_private_key=s.tls_key,
            connect_certificate=s.tls_cert,
            connect_private_key=s.tls_key,
            enable_mtls=True,
        )
    return tls


@contextlib.contextmanager
def open_session(s: CommonSettings):
    """``with open_session(settings) as session:`` – always closed, so the process can exit."""
    conf = build_config(s)
    try:
        session = zenoh.open(conf)
    except Exception as exc:  # noqa: BLE001  whatever zenoh says, the user gets one line
        raise UsageError(f"cannot open Zenoh session: {_first_line(exc)}") from None
    try:
        yield session
    finally:
        session.close()


def _first_line(exc: Exception) -> str:
    text = str(exc).strip()
    if "address already in use" in text.lower():
        match = re.search(r"bound to (\S+?):? \[", text)
        return f"address already in use: {match.group(1) if match else text[:120]}"
    return zenoh_error_text(exc)


def zenoh_error_text(exc: BaseException) -> str:
    """A zenoh error's first line without its Rust source location or Debug wrapping
    (``Json5Err(Message { msg: "..." })``, ``Str("...")``): noise for a user."""
    text = str(exc).strip()
    line = text.splitlines()[0] if text else type(exc).__name__
    line = re.sub(r"\s*at /\S+?\.rs:\d+(:\d+)?\.?", "", line)
    inner = re.search(r'msg: "((?:[^"\\]|\\.)*)"', line) or re.fullmatch(r'Str\("(.*)"\)', line)
    if inner:
        line = inner.group(1).replace('\\"', '"')
    if "\\n" in line:  # a JSON5 parse error drawn over lines: " --> 1:9\n  |\n1 | {lease: }\n ... = expected"
        where = re.match(r"\s*--> (\d+:\d+)", line)
        notes = [part.strip()[2:] for part in line.split("\\n") if part.strip().startswith("= ")]
        line = "not JSON5" + (f" at {where.group(1)}" if where else "") + (f": {notes[0]}" if notes else "")
    return line[:200]


def init_logging() -> None:
    """Zenoh's own log, as zenoh-python's examples set it up: ``RUST_LOG`` when set (e.g.
    ``RUST_LOG=zenoh=debug``), else errors only. Every entry point calls it first."""
    zenoh.init_log_from_env_or("error")


def selector(key: str, **parameters: object) -> zenoh.Selector:
    """``key?name=value;...`` built by Zenoh (zenoh.Parameters), not by hand; None values are
    left out."""
    given = {name: str(value) for name, value in parameters.items() if value is not None}
    return zenoh.Selector(key, zenoh.Parameters(given)) if given else zenoh.Selector(key)


def query_parameters(query: zenoh.Query) -> dict[str, str]:
    """A query's parameters (``?seq=3;stream=rgb``) as Zenoh parses them."""
    # zenoh's stub types Parameters.__iter__ as returning a list; at run time it is an iterator
    return dict(query.parameters)  # type: ignore[call-overload]
