"""``python -m bench`` (or ``visionmesh bench``): every benchmark, one table, bench/results.json."""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
import traceback

from bench.common import REPO, Row, assets_dir, machine
from shared.settings import UsageError

BENCHES = [
    "transport",
    "detector",
    "gpu",
    "pipeline",
    "tracker",
    "scale",
    "motion",
    "ros2",
    "depth",
    "recording",
    "zones",
    "startup",
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="a short run (fewer reps, fewer frames)")
    parser.add_argument("--only", default="", help=f"comma-separated subset of {','.join(BENCHES)}")
    parser.add_argument("--out", default=str(REPO / "bench" / "results.json"))


def table(rows: list[Row]) -> str:
    head = f"{'bench':<10}{'metric':<36}{'ours':>11}{'anchor':>11}  {'ratio':>7}  {'target':<16}{'met':<5}anchor is"
    lines = [head, "-" * len(head)]
    for r in rows:
        anchor = "" if r.anchor is None else f"{r.anchor:>11.4g}"
        ratio = "" if r.ratio is None else f"{r.ratio:.3f}"
        met = {True: "yes", False: "NO", None: ""}[r.met]
        lines.append(
            f"{r.bench:<10}{(r.metric + (' ' + r.unit if r.unit else '')):<36}{r.ours:>11.4g}"
            f"{anchor:>11}  {ratio:>7}  {r.target:<16}{met:<5}{r.anchor_name}"
        )
        if r.note:
            lines.append(f"{'':<10}  {r.note}")
    return "\n".join(lines)


def main(args) -> int:
    names = [n for n in (args.only.split(",") if args.only else BENCHES) if n]
    unknown = set(names) - set(BENCHES)
    if unknown:
        raise UsageError(f"unknown benchmark {sorted(unknown)[0]!r}")
    assets_dir()  # no assets: one line now, not a traceback after the first benches ran
    rows: list[Row] = []
    failures = []
    started = time.time()
    for name in names:
        print(f"== {name}", file=sys.stderr, flush=True)
        try:
            rows += importlib.import_module(f"bench.{name}").run(quick=args.quick)
        except Exception:  # one broken benchmark must not hide the others' figures
            failures.append(name)
            traceback.print_exc()
    print(table(rows))
    result = {
        "machine": machine(),
        "quick": args.quick,
        "seconds": round(time.time() - started, 1),
        "rows": [r.as_dict() for r in rows],
        "failed": failures,
    }
    with open(args.out, "w") as f:
        json.dump(result, f, indent=2)
    print(
        f"\n{len(rows)} figures; targets met: {sum(r.met is True for r in rows)}"
        f" of {sum(r.met is not None for r in rows)}; written to {args.out}"
    )
    return 1 if failures else 0


if __name__ == "__main__":  # python -m bench: the same as `visionmesh bench`
    from services.cli import main as visionmesh

    sys.exit(visionmesh(["bench", *sys.argv[1:]]))
