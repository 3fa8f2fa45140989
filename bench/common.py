"""What every benchmark shares: result rows, interleaved repetitions, medians, machine info, the
assets folder, and the CPU time and memory of the processes it measures.

Every figure is measured side by side with its anchor in the same run: the two alternate, rep
after rep, and the median of each is compared. On a noisy shared machine the ratio is what
means something, not the absolute times.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import urllib.request
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import psutil

from shared.assets import override_dir
from shared.settings import UsageError

REPO = Path(__file__).resolve().parents[1]


@dataclass
class Row:
    bench: str
    metric: str
    ours: float
    anchor: float | None = None
    anchor_name: str = ""
    unit: str = ""
    target: str = ""
    """e.g. '>= 0.95x' or '<= +0.1 ms'; empty for figures reported without a target."""
    met: bool | None = None
    note: str = ""
    samples: dict = field(default_factory=dict)

    @property
    def ratio(self) -> float | None:
        if self.anchor in (None, 0):
            return None
        return self.ours / self.anchor

    def as_dict(self) -> dict:
        d = asdict(self)
        d["ratio"] = self.ratio
        return d


def interleaved(runs: dict[str, Callable[[], float]], reps: int) -> dict[str, list[float]]:
    """Call each run once per rep, in alternating order, and collect the values."""
    out: dict[str, list[float]] = {name: [] for name in runs}
    names = list(runs)
    for rep in range(reps):
        for name in names if rep % 2 == 0 else reversed(names):
            out[name].append(runs[name]())
    return out


def median(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


def ratio_row(
    bench: str,
    metric: str,
    values: dict[str, list[float]],
    ours: str,
    anchor: str,
    unit: str,
    min_ratio: float | None = None,
    note: str = "",
    anchor_name: str = "",
) -> Row:
    """The medians of ``values[ours]`` and ``values[anchor]`` side by side (the anchor named
    ``anchor_name``, else by its key), with a ``>= min_ratio`` target where one is given."""
    o, a = median(values[ours]), median(values[anchor])
    samples = {k: [round(v, 4) for v in vs] for k, vs in values.items()}
    row = Row(bench, metric, o, a, anchor_name or anchor, unit, note=note, samples=samples)
    if min_ratio is not None:
        row.target = f">= {min_ratio:g}x"
        row.met = row.ratio is not None and row.ratio >= min_ratio
    return row


def python() -> str:
    return sys.executable


def machine() -> dict:
    info = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "processor": platform.processor(),
    }
    try:
        model = [
            line.split(":", 1)[1].strip()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("model name")
        ]
        info["cpu"] = model[0] if model else ""
        info["memory_gb"] = round(int(Path("/proc/meminfo").read_text().split()[1]) / 2**20, 1)
    except OSError:
        pass
    try:
        info["commit"] = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True
        ).stdout.strip()
    except OSError:
        pass
    return info


def assets_dir() -> Path:
    """The test material: $VISIONMESH_ASSETS or ../shared/data beside the checkout."""
    path = override_dir(beside_checkout=True)
    if not (path / "models").is_dir():  # one line, not a traceback per bench
        raise UsageError(f"no assets folder at {path} (expected models/, videos/): set VISIONMESH_ASSETS=DIR")
    return path


def peak_rss_mb(pid: int) -> float | None:
    """VmHWM: the most resident memory the process ever had."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def instance_of(cmdline: list[str]) -> str | None:
    return cmdline[cmdline.index("--instance") + 1] if "--instance" in cmdline[:-1] else None


class ChildWatch:
    """CPU time (user + system) and peak RSS of a process and its children, by ``--instance``.

    Call ``sample()`` while they run: a child's figures are lost once it exits, so the last
    values read before that are the ones kept. A child restarted under the same instance
    name starts its CPU time again.
    """

    def __init__(self, parent_pid: int, parent_name: str = "launcher"):
        self.parent = psutil.Process(parent_pid)
        self.parent_name = parent_name
        self.procs: dict[str, psutil.Process] = {}
        self.cpu_s: dict[str, float] = {}
        self.peak_rss_mb: dict[str, float] = {}
        self.rss_mb: dict[str, float] = {}

    def sample(self) -> None:
        try:
            for child in self.parent.children():
                if child.pid not in (p.pid for p in self.procs.values()):
                    try:
                        name = instance_of(child.cmdline())
                    except psutil.Error:
                        continue
                    if name is not None:
                        self.procs[name] = child
        except psutil.Error:
            pass
        for name, proc in [(self.parent_name, self.parent), *self.procs.items()]:
            try:
                with proc.oneshot():
                    t = proc.cpu_times()
                    rss = proc.memory_info().rss / 2**20
                peak = peak_rss_mb(proc.pid)
            except psutil.Error:
                continue
            self.cpu_s[name] = t.user + t.system
            self.rss_mb[name] = rss
            if peak is not None:
                self.peak_rss_mb[name] = peak

    def kill_leftovers(self) -> None:
        """SIGKILL children that outlived their parent (psutil checks the PID was not reused)."""
        for proc in self.procs.values():
            try:
                if proc.is_running():
                    proc.kill()
                    proc.wait(5)
            except psutil.Error:
                pass


def http_json(url: str, timeout: float = 2.0) -> dict | None:
    try:
        with urllib.request.urlopen(url, timeout=timeout) as resp:
            return json.loads(resp.read())
    except (OSError, ValueError):
        return None


def camera_stats(stats: dict | None, camera_id: str = "cam0") -> dict:
    """One camera's part of the monitor's ``/api/stats`` (empty where there is none yet)."""
    return ((stats or {}).get("cameras") or {}).get(camera_id) or {}
