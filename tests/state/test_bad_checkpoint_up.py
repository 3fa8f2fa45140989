"""The observed case end to end (#26): the tracker's checkpoint turned to random bytes while a
lossless `up` runs (the tracker killed -9 midway, its file damaged before it restarts). It used
to be a silent fresh start: 4 persons instead of 6, and `up` exited 0. Now the tracker sets the
file aside and says so, and the run fails loudly: `up` exits 1 naming the checkpoint.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.reliability.lossless_run import lossless_run


@pytest.mark.timeout(400)
def test_a_checkpoint_damaged_in_a_lossless_run_fails_it_loudly(shared_data, tmp_path):
    damaged: list[Path] = []

    def damage(settings: list[dict]) -> None:
        [tracker] = settings
        path = Path(tracker["state_dir"]) / f"tracker-{tracker['instance']}.state"
        path.write_bytes(os.urandom(4096))
        damaged.append(path)

    run = lossless_run(shared_data, tmp_path, kills=[("tracker", 700)], after_kill=damage)
    assert damaged, "no checkpoint to damage"
    assert run.code == 1, run.log[-3000:]
    assert "checkpoint was corrupt: counts restarted at frame" in run.log, run.log[-3000:]
    assert any("checkpoint was corrupt" in p for p in run.summary.get("problems", [])), run.summary
    assert "tracker checkpoint: corrupt: not a state file" in run.log  # the tracker's own error line
