"""The stats table that the monitor's dashboard and ``visionmesh stats`` print."""

from __future__ import annotations


def _f(v, digits=1) -> str:
    return "-" if v is None else (f"{v:.{digits}f}" if isinstance(v, float) else str(v))


def service_state(s: dict) -> str:
    """A service's state as shown: ``starting: loading the model`` while it starts (it is not down
    then, token or not), ``ERROR: <why>`` in error, its state while it is up, ``DOWN`` otherwise."""
    if s.get("state") == "starting":
        return "starting" + (f": {s['starting']}" if s.get("starting") else "")
    if s.get("state") == "error":
        return "ERROR" + (f": {s['error']}" if s.get("error") else "")
    return s.get("state", "") if s.get("up") else "DOWN"


def _labels(counts: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in counts.items()) or "0"


def zone_rows(stats: dict) -> list[str]:
    """A row per zone (occupancy now, entered) and per line (crossed in, out), per label."""
    rows = [
        f"zone {name:<16} occupancy {_labels(z.get('occupancy', {}))}   entered {_labels(z.get('entered', {}))}"
        for name, z in stats.get("zones", {}).items()
    ]
    rows += [
        f"line {name:<16} in {_labels(ln.get('in', {}))}   out {_labels(ln.get('out', {}))}"
        for name, ln in stats.get("lines", {}).items()
    ]
    return rows


def stats_table(stats: dict) -> str:
    lines = []
    for cam, c in sorted(stats.get("cameras", {}).items()):
        lines.append(
            f"camera {cam}   active tracks {c.get('active_tracks', 0)}   unique "
            + (", ".join(f"{k}={v}" for k, v in c.get("unique", {}).items()) or "-")
        )
        lines.append(f"  {'stage':<11}{'fps':>7}{'frames':>9}{'gaps':>7}{'p50 ms':>9}{'p95 ms':>9}{'p99 ms':>9}")
        for stage in ("frame", "detections", "tracks"):
            s = c.get("stages", {}).get(stage, {})
            lat = c.get("latency_ms", {}).get(stage, {})
            lines.append(
                f"  {stage:<11}{_f(s.get('fps')):>7}{_f(s.get('frames')):>9}{_f(s.get('seq_gaps')):>7}"
                f"{_f(lat.get('p50')):>9}{_f(lat.get('p95')):>9}{_f(lat.get('p99')):>9}"
            )
        lines.append(
            f"  {'detector':<11}detected {c.get('frames_detected', 0)}, gate-skipped"
            f" {c.get('frames_gate_skipped', 0)}, dropped {c.get('frames_dropped', 0)}"
        )
        inf = c.get("inference_ms", {})
        lines.append(
            f"  {'inference':<11}{'':>7}{'':>9}{'':>7}{_f(inf.get('p50')):>9}"
            f"{_f(inf.get('p95')):>9}{_f(inf.get('p99')):>9}"
        )
    lines += zone_rows(stats)
    services = stats.get("services", [])
    if services:
        lines.append(f"{'service':<10}{'instance':<22}{'state':<15}{'restarts':>9}{'decode errors':>15}")
        for s in services:
            state = service_state(s)
            lines.append(
                f"{s['service']:<10}{s['instance']:<22}{state:<15}{s.get('restarts', 0):>9}"
                f"{s.get('counters', {}).get('decode_errors', 0):>15}"
            )
    return "\n".join(lines) or "no cameras yet"
