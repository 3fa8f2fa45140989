"""A lossless verdict never passes after a silent fresh start (#26): a tracker checkpoint that was
corrupt or of an unknown version, or a state folder that is full, is named in the summary and in
up's exit line, and up exits 1 however well the run counted afterwards."""

from __future__ import annotations

import json
from types import SimpleNamespace

from services.monitor.run_summary import StateProblems, build_summary, checkpoint_problem, summary_lines
from services.up.verdict import verdict
from tests.samples import status

LOSSLESS = SimpleNamespace(flow="lossless")
COMPLETE = {"new": 6, "end": 6, "without_end": 0}


def test_checkpoint_notes_in_the_summary_words():
    assert (
        checkpoint_problem("corrupt: checksum mismatch (moved to tracker.ckpt.bad-1); counts restarted at frame 120")
        == "checkpoint was corrupt: counts restarted at frame 120; checksum mismatch (moved to tracker.ckpt.bad-1)"
    )
    assert (
        checkpoint_problem("unknown version 7 (moved to x); counts restarted at frame 3")
        == "checkpoint was of unknown version 7: counts restarted at frame 3; (moved to x)"
    )
    assert checkpoint_problem("corrupt: truncated: 3 of 24 bytes (removed); counts restarted").startswith(
        "checkpoint was corrupt: counts restarted; truncated"
    )
    assert checkpoint_problem("migrated from version 1") is None
    assert checkpoint_problem("") is None


def _verdict_of(tmp_path, problems: list[str], capsys) -> tuple[int, str]:
    snap = {"cameras": {"cam0": {"frames_in": 10, "frames_tracked": 10, "stages": {"detections": {"frames": 10}}}}}
    summary = build_summary(snap, COMPLETE, problems)
    path = tmp_path / "summary.json"
    path.write_text(json.dumps(summary))
    capsys.readouterr()
    code = verdict(LOSSLESS, str(path), ["cam0"])
    return code, capsys.readouterr().err


def test_a_fresh_start_after_a_corrupt_checkpoint_fails_the_run(tmp_path, capsys):
    book = StateProblems()
    note = "corrupt: not a state file (moved to t.bad); counts restarted at frame 57"
    book.note([status("tracker", "tracker", info={"checkpoint": note})])
    found = book.note([status("tracker", "tracker", info={})])  # its next start said nothing: kept
    assert found == ["checkpoint was corrupt: counts restarted at frame 57; not a state file (moved to t.bad)"]
    code, err = _verdict_of(tmp_path, found, capsys)
    assert code == 1
    assert "lossless run incomplete: checkpoint was corrupt: counts restarted at frame 57" in err
    assert _verdict_of(tmp_path, [], capsys)[0] == 0  # the same run without it passes


def test_a_full_state_folder_fails_the_run(tmp_path, capsys):
    book = StateProblems()
    error = "state folder full: /tmp/s/tracker.ckpt: No space left on device"
    found = book.note([status("tracker", "tracker", state="error", info={"error": error})])
    assert found == [f"{error} (tracker tracker)"]
    assert book.note([status("camera", "cam0", info={"error": "something else"})]) == found
    code, err = _verdict_of(tmp_path, found, capsys)
    assert code == 1 and "lossless run incomplete: state folder full: /tmp/s/tracker.ckpt" in err
    summary = build_summary({"cameras": {}}, COMPLETE, found)
    assert summary_lines(summary)[-1] == f"summary: {error} (tracker tracker)"
