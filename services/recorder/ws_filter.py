"""The one validation boundary for what a Foxglove WebSocket client sends (pure: no I/O).

``ClientFilter`` sees every frame of one client before foxglove-sdk does (``ws_gate.py`` relays
them) and every control message the server sends that client, so it knows which channels the
client was told about and which subscriptions it holds. A frame passes only as a bounded,
well-formed ``subscribe`` or ``unsubscribe`` naming advertised channels and held subscriptions;
everything else is dropped and counted by reason (``rejected.ws.<reason>``):

- ``too_large`` (over ``Limits.max_message_bytes``; the gate's WebSocket layer refuses it),
- ``rate`` (more than ``Limits.messages_per_s`` sustained, ``burst`` at once),
- ``binary`` (client publishing and service calls are not offered), ``bad_json``, ``bad_message``,
- ``unsupported_op`` (an operation of the protocol whose capability the server does not offer),
  ``unknown_op``,
- ``too_many_subscriptions`` (one message naming more than ``max_subscriptions``: refused whole),
  ``subscription_limit`` (a client holding that many already),
- ``unknown_channel``, ``duplicate_subscription``, ``unknown_subscription`` (per entry: the rest of
  the message still goes through).

So one message costs at most one JSON parse of a bounded text and a walk over a bounded list
(``tests/recording/test_foxglove_limits.py``: a 20,000-channel subscribe).
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

FORWARDED_OPS = ("subscribe", "unsubscribe")
CAPABILITY_OPS = (
    "advertise",
    "unadvertise",
    "getParameters",
    "setParameters",
    "subscribeParameterUpdates",
    "unsubscribeParameterUpdates",
    "subscribeConnectionGraph",
    "unsubscribeConnectionGraph",
    "fetchAsset",
)
"""Client operations of the protocol that need a capability this server does not advertise."""
MAX_ID = 2**32 - 1


@dataclass(frozen=True)
class Limits:
    max_message_bytes: int = 1 << 20
    max_subscriptions: int = 1024
    """Per message and per client: far more channels than a pipeline has."""
    messages_per_s: float = 50.0
    burst: int = 100
    max_clients: int = 32


@dataclass
class ClientFilter:
    limits: Limits = field(default_factory=Limits)
    clock: Callable[[], float] = time.monotonic
    channels: set[int] = field(default_factory=set)
    """Channel ids the server advertised to this client (and has not unadvertised)."""
    subscriptions: dict[int, int] = field(default_factory=dict)
    """Subscription id -> channel id, as forwarded."""
    rejected: Counter = field(default_factory=Counter)
    _tokens: float = -1.0
    _refilled: float = 0.0

    # -- server -> client ----------------------------------------------------------------------
    def from_server(self, text: str) -> None:
        """Note the channels a server control message advertises or withdraws."""
        if '"advertise"' not in text and '"unadvertise"' not in text:
            return  # cheap: most server text is status and server info
        try:
            msg = json.loads(text)
        except ValueError:
            return
        if not isinstance(msg, dict):
            return
        if msg.get("op") == "advertise":
            self.channels.update(c["id"] for c in msg.get("channels", []) if isinstance(c.get("id"), int))
        elif msg.get("op") == "unadvertise":
            gone = set(msg.get("channelIds", []))
            self.channels -= gone
            self.subscriptions = {s: c for s, c in self.subscriptions.items() if c not in gone}

    # -- client -> server ----------------------------------------------------------------------
    def from_client(self, frame: str | bytes) -> str | None:
        """The text to forward to the server for one client frame, or None (counted)."""
        if not self._take_token():
            return self._reject("rate")
        if isinstance(frame, bytes):
            return self._reject("binary")
        try:
            msg = json.loads(frame)
        except ValueError:
            return self._reject("bad_json")
        if not isinstance(msg, dict) or not isinstance(msg.get("op"), str):
            return self._reject("bad_message")
        op = msg["op"]
        if op == "subscribe":
            return self._subscribe(msg.get("subscriptions"))
        if op == "unsubscribe":
            return self._unsubscribe(msg.get("subscriptionIds"))
        return self._reject("unsupported_op" if op in CAPABILITY_OPS else "unknown_op")

    def _subscribe(self, entries) -> str | None:
        if not isinstance(entries, list):
            return self._reject("bad_message")
        if len(entries) > self.limits.max_subscriptions:
            return self._reject("too_many_subscriptions")
        out = []
        for entry in entries:
            reason = self._check_subscription(entry)
            if reason:
                self.rejected[reason] += 1
                continue
            self.subscriptions[entry["id"]] = entry["channelId"]
            out.append({"id": entry["id"], "channelId": entry["channelId"]})
        return json.dumps({"op": "subscribe", "subscriptions": out}) if out else None

    def _check_subscription(self, entry) -> str:
        if not isinstance(entry, dict):
            return "bad_message"
        sid, cid = entry.get("id"), entry.get("channelId")
        if not (_is_id(sid) and _is_id(cid)):
            return "bad_message"
        if cid not in self.channels:
            return "unknown_channel"
        if sid in self.subscriptions:
            return "duplicate_subscription"
        if len(self.subscriptions) >= self.limits.max_subscriptions:
            return "subscription_limit"
        return ""

    def _unsubscribe(self, ids) -> str | None:
        if not isinstance(ids, list):
            return self._reject("bad_message")
        if len(ids) > self.limits.max_subscriptions:
            return self._reject("too_many_subscriptions")
        held = [i for i in ids if _is_id(i) and i in self.subscriptions]
        if len(held) < len(ids):
            self.rejected["unknown_subscription"] += len(ids) - len(held)
        for i in held:
            del self.subscriptions[i]
        return json.dumps({"op": "unsubscribe", "subscriptionIds": held}) if held else None

    def _take_token(self) -> bool:
        now = self.clock()
        if self._tokens < 0:
            self._tokens, self._refilled = float(self.limits.burst), now
        self._tokens = min(self.limits.burst, self._tokens + (now - self._refilled) * self.limits.messages_per_s)
        self._refilled = now
        if self._tokens < 1:
            return False
        self._tokens -= 1
        return True

    def _reject(self, reason: str) -> str | None:
        """Count a refused frame; None (nothing to forward), for ``return self._reject(...)``."""
        self.rejected[reason] += 1
        return None


def _is_id(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= MAX_ID
