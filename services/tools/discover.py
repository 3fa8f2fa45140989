"""How the topic tools find a pipeline: the endpoints given, or the local one ``up`` and
docker compose publish (tcp/127.0.0.1:7447), and one line saying where they looked when
nothing answers."""

from __future__ import annotations

import contextlib
import socket
import time

import msgspec

from shared.keys import Keys
from shared.settings import CommonSettings
from shared.zsession import open_session

LOCAL_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where ``visionmesh up`` and the compose file listen for tools by default."""


class NotFound(Exception):
    """No pipeline where the tool looked: exit 1 with this line."""


def with_default_endpoint(s: CommonSettings) -> CommonSettings:
    """No endpoint, config file or raw config given: connect to the local pipeline."""
    if s.connect or s.config or s.cfg or s.zenoh_mode == "router":
        return s
    return msgspec.structs.replace(s, connect=[LOCAL_ENDPOINT])


def _tcp_open(endpoint: str, timeout_s: float = 1.0) -> bool:
    proto, _, address = endpoint.split("#", 1)[0].split("?", 1)[0].partition("/")
    if proto not in ("tcp", "tls", "ws"):
        return True  # nothing cheap to try: let zenoh say
    host, _, port = address.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            return True
    except (OSError, ValueError):
        return False


def where(s: CommonSettings) -> str:
    return ", ".join(s.connect) or "the Zenoh config given"


def services_found(session, keys: Keys, timeout_s: float) -> list[str]:
    """Liveliness tokens of the pipeline's services, asked again until some come; while none is
    ready yet, the status keys of those still starting (they answer stats queries already)."""
    deadline = time.monotonic() + timeout_s
    while True:
        found = [str(r.ok.key_expr) for r in session.liveliness().get(keys.liveliness("*", "*"), timeout=0.5) if r.ok]
        if found or time.monotonic() >= deadline:
            return found or [str(r.ok.key_expr) for r in session.get(keys.stats("*", "*"), timeout=0.5) if r.ok]
        time.sleep(0.1)


@contextlib.contextmanager
def pipeline_session(s: CommonSettings, timeout_s: float = 3.0):
    """``with pipeline_session(s) as (session, tokens):`` a session that reaches a pipeline
    (at least one service token under the prefix), else NotFound saying where it looked."""
    s = with_default_endpoint(s)
    unreachable = [e for e in s.connect if not _tcp_open(e)]
    if s.connect and len(unreachable) == len(s.connect):
        hint = " (the port 'visionmesh up' and compose publish)" if s.connect == [LOCAL_ENDPOINT] else ""
        raise NotFound(
            f"no pipeline found: nothing listens on {where(s)}{hint};"
            " start one with 'visionmesh up', or pass -e ENDPOINT"
        )
    with open_session(s) as session:
        tokens = services_found(session, Keys(s.prefix), timeout_s)
        if not tokens:
            raise NotFound(
                f"no visionmesh service with prefix {s.prefix!r} answered at {where(s)}"
                f" within {timeout_s:g} s (another --prefix?)"
            )
        yield session, tokens
