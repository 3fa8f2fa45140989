"""services/up/checks.py and shared/checks.py: each bad `up` setting is one UsageError naming it."""

from __future__ import annotations

import msgspec
import pytest

from services.up.checks import check_up
from services.up.launcher import UpSettings
from shared.checks import check_fps, check_writable_file, split_args
from shared.settings import UsageError


def test_split_args_reports_unbalanced_quotes():
    assert split_args("camera_args", "--resize '640x360'") == ["--resize", "640x360"]
    with pytest.raises(UsageError, match="invalid setting camera_args: no closing quotation in"):
        split_args("camera_args", "--resize '640x360")


@pytest.mark.parametrize("fps", [1e-300, float("nan"), float("inf"), -1.0, 1e6])
def test_absurd_rates(fps):
    with pytest.raises(UsageError, match="invalid setting fps"):
        check_fps(fps)


@pytest.mark.parametrize("fps", [None, 0, 0.5, 30, 1000])
def test_sane_rates(fps):
    check_fps(fps)


def test_writable_file(tmp_path):
    check_writable_file(str(tmp_path / "new" / "summary.json"), "summary_json")
    assert not (tmp_path / "new" / "summary.json").exists()  # the probe leaves nothing behind
    (tmp_path / "a_file").write_text("x")
    with pytest.raises(UsageError, match="summary_json: .* is a folder"):
        check_writable_file(str(tmp_path), "summary_json")
    with pytest.raises(UsageError, match="events_log: cannot write .*a_file is not a folder"):
        check_writable_file(str(tmp_path / "a_file" / "events.jsonl"), "events_log")


def test_check_up_runs_every_check(tmp_path):
    check_up(UpSettings())
    for bad in (
        {"services": []},
        {"monitor_args": '"'},
        {"fps": 1e-300},
        {"summary_json": str(tmp_path)},
        {"events_log": str(tmp_path)},
    ):
        with pytest.raises(UsageError):
            check_up(msgspec.structs.replace(UpSettings(), **bad))
