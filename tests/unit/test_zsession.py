"""shared/zsession.py's config: ``--cfg`` values are JSON5 as zenoh takes them, a bare word is a
string, anything else zenoh refuses is one line naming the key; closed_config is the config of
the flags it names. Each value is read back from the real zenoh.Config (``get_json``)."""

from __future__ import annotations

import json

import pytest

from shared.settings import CommonSettings, UsageError
from shared.zsession import build_config, closed_config

CA = "transport/link/tls/root_ca_certificate"


def _cfg(*entries: str):
    return build_config(CommonSettings(multicast_scouting=False, cfg=list(entries)))


@pytest.mark.parametrize(
    "entry, key, expected",
    [
        # JSON5: an unquoted key, a trailing comma, single quotes
        ("transport/link/tx:{lease: 5000}", "transport/link/tx/lease", 5000),
        ("transport/link/tx:{lease: 5000, keep_alive: 2,}", "transport/link/tx/keep_alive", 2),
        ("connect/endpoints:['tcp/127.0.0.1:7447']", "connect/endpoints", ["tcp/127.0.0.1:7447"]),
        ('mode:"client"', "mode", "client"),
        ("scouting/multicast/enabled:true", "scouting/multicast/enabled", True),
        ("transport/link/tx/lease:7000", "transport/link/tx/lease", 7000),
        # a bare word is a string
        ("mode:client", "mode", "client"),
        (f"{CA}:/etc/ca.pem", CA, "/etc/ca.pem"),
    ],
)
def test_a_json5_value_reaches_the_config(entry, key, expected):
    assert json.loads(_cfg(entry).get_json(key)) == expected


def test_cfg_comes_after_the_flags():
    conf = build_config(CommonSettings(multicast_scouting=False, cfg=["scouting/multicast/enabled:true"]))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is True


@pytest.mark.parametrize(
    "entry, message",
    [
        ("transport/link/tx:{lease: }", "transport/link/tx={lease: }: not JSON5 at 1:9: expected "),
        ("connect/endpoints:tcp/127.0.0.1:7447", "connect/endpoints=tcp/127.0.0.1:7447: not JSON5 at 1:1"),
        ("transport/link/tx/lease:soon", "transport/link/tx/lease=soon: error parsing number"),
        ("mode:bogus", "mode=bogus: unknown variant `bogus`, expected one of"),
        ("transport/foo:1", "transport/foo=1: unknown key"),
    ],
)
def test_a_value_zenoh_refuses_is_one_line_naming_the_key(entry, message):
    with pytest.raises(UsageError) as caught:
        _cfg(entry)
    text = str(caught.value)
    assert text.startswith(f"bad Zenoh config {message}"), text
    assert "\n" not in text and "\\n" not in text and ".rs:" not in text, text


def test_cfg_without_a_colon():
    with pytest.raises(UsageError, match="^bad --cfg 'transport/link/tx': expected KEY:VALUE$"):
        _cfg("transport/link/tx")


def test_closed_config_is_the_config_of_its_flags():
    conf = closed_config(connect=["tcp/127.0.0.1:7447"])
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("transport/shared_memory/enabled")) is True


def test_closed_config_modes_listeners_shm_and_cfg():
    client = closed_config(connect=["tcp/127.0.0.1:7447"], mode="client", shm=False)
    assert json.loads(client.get_json("mode")) == "client"
    assert json.loads(client.get_json("transport/shared_memory/enabled")) is False
    router = closed_config(listen=["tcp/127.0.0.1:7448"], mode="router", cfg=["scouting/gossip/enabled:true"])
    assert json.loads(router.get_json("mode")) == "router"
    assert json.loads(router.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7448"]
    assert json.loads(router.get_json("scouting/gossip/enabled")) is True
