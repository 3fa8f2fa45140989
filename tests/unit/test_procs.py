"""shared/procs.py: wait_for's three outcomes, and the children it watches, with real processes."""

from __future__ import annotations

import sys
import time

import pytest

from shared.procs import ManagedProcess, retry_port_clash, stop_all, wait_for


def _python(tmp_path, name: str, code: str) -> ManagedProcess:
    return ManagedProcess(name, [sys.executable, "-c", code], tmp_path)


def test_wait_for_returns_the_first_true_value():
    calls = iter([0, None, "", "ready", "later"])
    assert wait_for(lambda: next(calls), 5, 0) == "ready"


def test_wait_for_times_out_with_none_or_says_what_it_waited_for():
    started = time.monotonic()
    assert wait_for(lambda: 0, 0.2, 0.05) is None
    assert time.monotonic() - started >= 0.2
    with pytest.raises(RuntimeError, match=r"timed out after 0.1 s waiting for the answer"):
        wait_for(lambda: False, 0.1, 0.05, what="the answer")


def test_wait_for_stops_when_a_child_it_depends_on_exits(tmp_path):
    child = _python(tmp_path, "quitter", "print('bad config'); raise SystemExit(3)")
    with pytest.raises(RuntimeError, match=r"(?s)quitter exited with 3 while waiting for the router:.*bad config"):
        wait_for(lambda: False, 30, 0.05, procs=[child], what="the router")


def test_a_timeout_ends_with_the_logs_of_the_children(tmp_path):
    child = _python(tmp_path, "sleeper", "import time; print('still starting', flush=True); time.sleep(60)")
    try:
        wait_for(lambda: "still starting" in child.log(), 10, 0.05)
        logged = r"(?s)timed out after 0.2 s waiting for the router\n--- sleeper\nstill starting"
        with pytest.raises(RuntimeError, match=logged):
            wait_for(lambda: False, 0.2, 0.05, procs=[child], what="the router")
    finally:
        stop_all([child])
    assert not child.alive()


def test_retry_port_clash_runs_again_only_for_a_lost_port():
    tries = []

    def clash():
        tries.append(1)
        if len(tries) < 3:
            raise RuntimeError("router exited with 1 while waiting for x:\nError: Address already in use")
        return "bound"

    assert retry_port_clash(clash) == "bound" and len(tries) == 3
    with pytest.raises(RuntimeError, match="other"):
        retry_port_clash(lambda: (_ for _ in ()).throw(RuntimeError("other")))
