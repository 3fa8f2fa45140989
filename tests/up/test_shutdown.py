"""#26: Ctrl-C or SIGTERM stops up and everything it started within 5 s, double signals
included, with both cores saturated by two busy loops this test starts (and stops by PID).

Three runs here, one per moment (during pre-flight, while the consumers start, once all run);
tests/up/stress_shutdown.py repeats it 200 times."""

from __future__ import annotations

import signal

import pytest

from tests.up.shutdown import MOMENTS, busy_cores, stop_once

STOP_WITHIN_S = 5.0
"""The issue's bound: up's own deadline is 3.5 s (services/up/run.py STOP_TIMEOUT_S), then SIGKILL."""


@pytest.mark.timeout(900)
def test_double_signal_under_load_stops_everything(tmp_path, shared_data):
    up_args = ["--source", "synthetic", "--assets", str(shared_data), "--http", "", "--quiet"]
    results = {}
    with busy_cores(2):
        for moment, signum in zip(MOMENTS, (signal.SIGTERM, signal.SIGINT, signal.SIGTERM)):
            results[moment] = stop_once(tmp_path, up_args, moment, signum)
    for moment, (elapsed, left) in results.items():
        assert not left, f"{moment}: still running after {elapsed:.1f} s: {left}"
        assert elapsed <= STOP_WITHIN_S, f"{moment}: everything stopped only after {elapsed:.1f} s"
