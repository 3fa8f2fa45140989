"""The Foxglove client frame filter alone (services/recorder/ws_filter.py): what passes, what is
refused and counted, with the server's advertisements and a fake clock built here."""

from __future__ import annotations

import json

from services.recorder.ws_filter import ClientFilter, Limits


def advertised(*ids: int, limits: Limits | None = None, clock=lambda: 0.0) -> ClientFilter:
    flt = ClientFilter(limits or Limits(), clock)
    flt.from_server(json.dumps({"op": "advertise", "channels": [{"id": i, "topic": f"/t{i}"} for i in ids]}))
    return flt


def subscribe(*pairs) -> str:
    return json.dumps({"op": "subscribe", "subscriptions": [{"id": s, "channelId": c} for s, c in pairs]})


def test_known_channels_pass_and_unknown_ones_are_dropped_each_counted():
    flt = advertised(1, 2)
    out = json.loads(flt.from_client(subscribe((10, 1), (11, 99), (12, 2), (10, 2))))
    assert out["subscriptions"] == [{"id": 10, "channelId": 1}, {"id": 12, "channelId": 2}]
    assert flt.rejected == {"unknown_channel": 1, "duplicate_subscription": 1}


def test_a_list_over_the_limit_is_refused_whole():
    flt = advertised(1, limits=Limits(max_subscriptions=3))
    assert flt.from_client(subscribe(*[(i, 1) for i in range(4)])) is None
    assert flt.rejected == {"too_many_subscriptions": 1} and not flt.subscriptions
    assert flt.from_client(subscribe(*[(i, 1) for i in range(3)])) is not None
    assert flt.from_client(subscribe((9, 1))) is None and flt.rejected["subscription_limit"] == 1


def test_unadvertised_channels_take_their_subscriptions_along():
    flt = advertised(1, 2)
    flt.from_client(subscribe((10, 1), (11, 2)))
    flt.from_server(json.dumps({"op": "unadvertise", "channelIds": [1]}))
    assert flt.subscriptions == {11: 2} and flt.channels == {2}
    out = flt.from_client(json.dumps({"op": "unsubscribe", "subscriptionIds": [10, 11, "x"]}))
    assert json.loads(out)["subscriptionIds"] == [11]
    assert flt.rejected == {"unknown_subscription": 2}


def test_malformed_and_unoffered_frames_are_refused_by_reason():
    flt = advertised(1)
    frames = {
        b"\x01abc": "binary",
        "{": "bad_json",
        "[1, 2]": "bad_message",
        '{"op": 3}': "bad_message",
        '{"op": "subscribe", "subscriptions": 5}': "bad_message",
        '{"op": "setParameters", "parameters": []}': "unsupported_op",
        '{"op": "launchMissiles"}': "unknown_op",
        subscribe((True, 1)): "bad_message",
        subscribe((-1, 1)): "bad_message",
        subscribe((2**32, 1)): "bad_message",
    }
    for frame, reason in frames.items():
        flt.rejected.clear()
        assert flt.from_client(frame) is None
        assert flt.rejected == {reason: 1}, frame


def test_a_flood_is_rate_limited_and_the_budget_refills():
    now = [0.0]
    flt = advertised(1, limits=Limits(messages_per_s=10, burst=5), clock=lambda: now[0])
    unsub = json.dumps({"op": "unsubscribe", "subscriptionIds": []})
    for _ in range(8):
        flt.from_client(unsub)
    assert flt.rejected["rate"] == 3
    now[0] += 0.5  # five more tokens
    flt.rejected.clear()
    for _ in range(5):
        flt.from_client(unsub)
    assert "rate" not in flt.rejected
