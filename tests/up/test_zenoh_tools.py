"""Zenoh's own tools: RUST_LOG reaches Zenoh's log in every entry point, and selectors are built
and parsed by zenoh.Parameters (shared/zsession.py)."""

from __future__ import annotations

import os
import subprocess
import threading

import zenoh

from shared.procs import free_port, visionmesh, wait_for
from shared.zsession import closed_config, query_parameters, selector


def _router_log(rust_log: str | None) -> str:
    """The router's output up to its ready line, with RUST_LOG set to ``rust_log`` (or unset).
    (Zenoh's log goes to stdout, ours to stderr.)"""
    env = {k: v for k, v in os.environ.items() if k != "RUST_LOG"}
    if rust_log:
        env["RUST_LOG"] = rust_log
    port = free_port()
    proc = subprocess.Popen(
        visionmesh("router", "-l", f"tcp/127.0.0.1:{port}"),
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    try:
        wait_for(lambda: any("ready" in line for line in lines), 60, step=0.1, what="the router")
    finally:
        proc.terminate()
        proc.wait(30)
        reader.join(10)
    return "".join(lines)


def test_rust_log_reaches_zenoh():
    assert "zenoh::net::runtime" in _router_log("zenoh=info")
    assert "zenoh::net::runtime" not in _router_log(None)  # errors only by default


def test_selector_parameters_round_trip_through_zenoh():
    port = free_port()
    seen: list[dict[str, str]] = []
    with zenoh.open(closed_config(listen=[f"tcp/127.0.0.1:{port}"], connect=[])) as session:

        def on_query(query):
            seen.append(query_parameters(query))
            query.reply(query.key_expr, b"ok")

        queryable = session.declare_queryable("vm/cam0/snapshot", on_query)
        replies = list(session.get(selector("vm/cam0/snapshot", seq=3, stream="rgb", box="1.5,2,3,4", gone=None)))
        queryable.undeclare()
    assert [r.ok.payload.to_bytes() for r in replies if r.ok] == [b"ok"]
    assert seen == [{"seq": "3", "stream": "rgb", "box": "1.5,2,3,4"}]
    assert str(selector("vm/x")) == "vm/x"
