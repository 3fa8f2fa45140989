"""The guards of shared/service.py: a Rust panic (a BaseException) is counted and survived,
Ctrl-C and exits pass, and a worker that cannot carry on ends its process with status 70."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest
import zenoh

from shared.service import EXIT_WORKER_DIED, Service
from shared.settings import CommonSettings, UsageError
from shared.zsession import closed_config
from tests.harness import REPO

CLOSED = CommonSettings(multicast_scouting=False, instance="guard-test")


def _session() -> zenoh.Session:
    return zenoh.open(closed_config(cfg=["listen/endpoints:[]"]))  # listens nowhere


class PanicException(BaseException):
    """Stands in for pyo3_runtime.PanicException, which exists only after a real panic."""


@pytest.fixture
def svc():
    with _session() as session:
        service = Service(session, "tool", CLOSED)
        yield service
        service.close()


def test_guard_counts_a_panic_and_carries_on(svc):
    with svc.guard("publish"):
        raise PanicException("called `Result::unwrap()` on an `Err` value")
    with svc.guard("publish"):
        raise ValueError("bad")
    assert svc.counters["publish_errors"] == 2
    assert svc.counters["panics"] == 1
    assert "publish" in svc.info["last_error"]


@pytest.mark.parametrize("exc", [KeyboardInterrupt, SystemExit])
def test_guard_lets_interrupts_through(svc, exc):
    with pytest.raises(exc), svc.guard("publish"):
        raise exc()


def test_a_bad_instance_is_a_usage_error():
    with _session() as session, pytest.raises(UsageError, match="invalid instance"):
        Service(session, "tool", CommonSettings(instance="a/b"))


def test_a_worker_that_cannot_carry_on_exits_the_process():
    code = textwrap.dedent("""
        import threading, zenoh
        from shared.service import Service
        from shared.settings import CommonSettings
        from shared.zsession import closed_config
        session = zenoh.open(closed_config(cfg=["listen/endpoints:[]"]))
        svc = Service(session, "tool", CommonSettings(instance="dies"))
        def step():
            raise RuntimeError("always")
        svc.worker("work", step, max_failures=3)
        threading.Event().wait(20)
    """)
    result = subprocess.run(
        [sys.executable, "-c", code], check=False, cwd=REPO, capture_output=True, text=True, timeout=30
    )
    assert result.returncode == EXIT_WORKER_DIED, result.stderr[-2000:]
    assert "worker work failed 3 times in a row" in result.stderr


def test_a_worker_that_fails_says_so_in_its_status_before_it_exits():
    """The failure policy of Service.worker: counted, logged, state error with the reason, exit 70."""
    code = textwrap.dedent("""
        import threading, zenoh
        from shared import messages as m
        from shared.service import Service
        from shared.settings import CommonSettings
        from shared.zsession import closed_config
        session = zenoh.open(closed_config(cfg=["listen/endpoints:[]"]))
        svc = Service(session, "tool", CommonSettings(instance="dies"))
        seen = []
        svc._status_pub = type("P", (), {"put": lambda self, payload: seen.append(m.decode(payload, m.Status))})()
        calls = []
        def step():
            calls.append(1)
            if len(calls) > 2:  # two good calls, then it cannot carry on
                raise OSError(28, "No space left on device")
        real_exit = __import__("os")._exit
        def report(code):
            st = seen[-1]
            print("STATUS", st.state, st.counters.get("work_errors"), st.info.get("error"), flush=True)
            real_exit(code)
        __import__("os")._exit = report
        svc.worker("work", step, max_failures=2)
        threading.Event().wait(20)
    """)
    result = subprocess.run(
        [sys.executable, "-c", code], check=False, cwd=REPO, capture_output=True, text=True, timeout=30
    )
    assert result.returncode == EXIT_WORKER_DIED, result.stderr[-2000:]
    line = next(x for x in result.stdout.splitlines() if x.startswith("STATUS"))
    assert line.startswith("STATUS error 2 worker work failed 2 times in a row"), line
    assert "No space left on device" in line


def test_a_counter_past_int64_is_clamped_so_the_status_still_encodes(svc):
    svc.counters["frames_dropped"] = 2**70
    from shared import messages as m

    status = m.decode(m.encode(svc.status()), m.Status)
    assert status.counters["frames_dropped"] == 2**63 - 1
