"""Soak: the live pipeline on the demo video for a long while; memory, latency and drops over time.

    python bench/soak.py [--duration 600] [--interval 10] [--out bench/soak]

Every interval: the RSS of each service (``visionmesh up``'s children, by ``--instance``), the
monitor's end-to-end latency p50/p99 over that interval (its window is set to the interval)
and the seq gaps per stage. Prints the drift per service (first vs last sample, slope per
hour over all samples and over the second half, where start-up growth is over) and writes
soak.json and soak.png to --out. Not part of ``python -m bench``: it runs for minutes.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench.common import REPO, ChildWatch, camera_stats, http_json, machine  # noqa: E402
from bench.pipeline import up_argv  # noqa: E402
from services.monitor.stats import STAGES  # noqa: E402
from shared.procs import ManagedProcess, free_port, retry_port_clash, wait_for  # noqa: E402


def sample_loop(duration: float, interval: float, log_dir: Path) -> list[dict]:
    port = free_port()
    proc = ManagedProcess("up-soak", up_argv(port, "--monitor-args", f"--window-s {interval:g}"), log_dir)
    url = f"http://127.0.0.1:{port}/api/stats"
    watch = ChildWatch(proc.pid)
    samples = []
    try:
        wait_for(
            lambda: camera_stats(http_json(url)).get("frames_tracked", 0) > 0,
            90,
            0.2,
            procs=[proc],
            what="tracks at the monitor",
        )
        started = time.monotonic()
        next_t = started + interval
        while time.monotonic() - started < duration - 1e-6:
            time.sleep(max(0.0, next_t - time.monotonic()))
            next_t += interval
            if not proc.alive():
                raise RuntimeError(f"visionmesh up exited with {proc.popen.returncode}:\n{proc.log_tail()}")
            watch.sample()
            stats = http_json(url) or {}
            cam = camera_stats(stats)
            lat = cam.get("latency_ms", {}).get("tracks", {})
            stages = cam.get("stages", {})
            samples.append(
                {
                    "t_s": round(time.monotonic() - started, 2),
                    "rss_mb": {k: round(v, 2) for k, v in watch.rss_mb.items()},
                    "cpu_s": {k: round(v, 3) for k, v in watch.cpu_s.items()},
                    "p50_ms": lat.get("p50"),
                    "p99_ms": lat.get("p99"),
                    "frames": {s: stages.get(s, {}).get("frames", 0) for s in STAGES},
                    "seq_gaps": {s: stages.get(s, {}).get("seq_gaps", 0) for s in STAGES},
                    "restarts": {s["instance"]: s["restarts"] for s in stats.get("services", [])},
                }
            )
            print(
                f"  t={samples[-1]['t_s']:6.0f} s  rss "
                + " ".join(f"{k}={v:.0f}" for k, v in samples[-1]["rss_mb"].items())
                + f"  p50/p99 {lat.get('p50', float('nan')):.1f}/{lat.get('p99', float('nan')):.1f} ms"
                f"  gaps {samples[-1]['seq_gaps']}",
                file=sys.stderr,
                flush=True,
            )
    finally:
        proc.stop()
        watch.kill_leftovers()
    return samples


def slope_per_hour(t_s: list[float], values: list[float]) -> float:
    pairs = [(t, v) for t, v in zip(t_s, values) if v is not None]
    if len(pairs) < 2:
        return float("nan")
    t, v = np.array(pairs, float).T
    return float(np.polyfit(t / 3600.0, v, 1)[0])


def drift(samples: list[dict]) -> list[dict]:
    """One line per series: first, last, slope/h over all samples and over the second half."""
    t = [s["t_s"] for s in samples]
    half = len(samples) // 2
    series = {f"RSS {k} (MB)": [s["rss_mb"].get(k) for s in samples] for k in samples[-1]["rss_mb"]}
    series["e2e p50 (ms)"] = [s["p50_ms"] for s in samples]
    series["e2e p99 (ms)"] = [s["p99_ms"] for s in samples]
    return [
        {
            "series": name,
            "first": vals[0],
            "last": vals[-1],
            "slope_per_h": slope_per_hour(t, vals),
            "slope_per_h_2nd_half": slope_per_hour(t[half:], vals[half:]),
        }
        for name, vals in series.items()
    ]


def drops(samples: list[dict]) -> dict:
    last = samples[-1]
    return {
        s: {
            "frames": last["frames"][s],
            "seq_gaps": last["seq_gaps"][s],
            "gap_pct": round(100 * last["seq_gaps"][s] / max(1, last["frames"][s] + last["seq_gaps"][s]), 3),
        }
        for s in STAGES
    }


def table(lines: list[dict], drop: dict, samples: list[dict]) -> str:
    def f(v):
        return "-" if v is None else f"{v:.2f}"

    out = [f"{'series':<28}{'first':>10}{'last':>10}{'slope/h':>12}{'2nd half/h':>12}"]
    out.append("-" * len(out[0]))
    for d in lines:
        out.append(
            f"{d['series']:<28}{f(d['first']):>10}{f(d['last']):>10}{f(d['slope_per_h']):>12}"
            f"{f(d['slope_per_h_2nd_half']):>12}"
        )
    out.append("")
    out.append(
        "drops: "
        + ", ".join(
            f"{s} {d['seq_gaps']} gaps of {d['frames'] + d['seq_gaps']} ({d['gap_pct']}%)" for s, d in drop.items()
        )
    )
    restarts = {k: v for k, v in samples[-1]["restarts"].items() if v}
    out.append(f"restarts: {restarts or 'none'}")
    return "\n".join(out)


def plot(samples: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([s["t_s"] for s in samples]) / 60.0
    fig, (ax_rss, ax_lat, ax_gap) = plt.subplots(3, 1, figsize=(9, 10), sharex=True)
    for name in samples[-1]["rss_mb"]:
        ax_rss.plot(t, [s["rss_mb"].get(name, np.nan) for s in samples], marker=".", label=name)
    ax_rss.set_ylabel("RSS (MB)")
    ax_rss.legend(loc="upper left", fontsize="small", ncol=3)
    ax_rss.set_title("visionmesh up, live, demo video: soak")
    for key, label in (("p50_ms", "e2e p50"), ("p99_ms", "e2e p99")):
        ax_lat.plot(t, [np.nan if s[key] is None else s[key] for s in samples], marker=".", label=label)
    ax_lat.set_ylabel("latency (ms), per interval")
    ax_lat.legend(loc="upper left", fontsize="small")
    for stage in STAGES:
        ax_gap.plot(t, [s["seq_gaps"][stage] for s in samples], marker=".", label=stage)
    ax_gap.set_ylabel("seq gaps (cumulative)")
    ax_gap.set_xlabel("minutes after warm-up")
    ax_gap.legend(loc="upper left", fontsize="small")
    for ax in (ax_rss, ax_lat, ax_gap):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> int:
    p = argparse.ArgumentParser(prog="python bench/soak.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=600.0, help="seconds, after warm-up")
    p.add_argument("--interval", type=float, default=10.0, help="seconds between samples")
    p.add_argument("--out", default=str(REPO / "bench" / "soak"), help="folder for soak.json and soak.png")
    a = p.parse_args()
    if a.interval <= 0 or a.duration < a.interval:
        p.error("need --interval > 0 and --duration >= --interval")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="bench-soak-") as tmp:
        samples = retry_port_clash(lambda: sample_loop(a.duration, a.interval, Path(tmp)))
    lines, drop = drift(samples), drops(samples)
    print(table(lines, drop, samples))
    with open(out / "soak.json", "w") as f:
        json.dump(
            {
                "machine": machine(),
                "duration_s": a.duration,
                "interval_s": a.interval,
                "drift": lines,
                "drops": drop,
                "samples": samples,
            },
            f,
            indent=2,
        )
    plot(samples, out / "soak.png")
    print(f"\nwritten: {out / 'soak.json'}, {out / 'soak.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
