"""A finite run's summary from the monitor's stats document. Pure, no I/O.

Frames are counted honestly, each in one place (#27): ``frames_detected`` (inferred),
``frames_gate_skipped`` (the motion gate said nothing moved: published as a skipped Detections,
tracked, never inferred) and ``frames_dropped`` (live flow replaced a stale frame: never
published). They come from the detectors' Status counters (services/monitor/detector_counts.py),
per camera where the detector splits them, and from what the monitor saw itself, whichever is
more (a restarted monitor missed some). ``lost`` is what none of them explains.

Objects are counted per fused object: one object seen by several cameras has one ``new`` and one
``end`` in all, possibly on two cameras (a handover), so they are summed over every camera.

A service whose state was lost or cannot be written says so in its Status (the team's names:
the tracker's ``info["checkpoint"]``, any service's ``info["error"]``); the summary's
``problems`` names it, and ``up``'s lossless verdict fails on it however well the run counted
afterwards (#26): never a pass after a silent fresh start.
"""

from __future__ import annotations

from services.monitor.detector_counts import camera_split, detector_counts

CHECKPOINT_LOST = ("corrupt", "unknown version")
"""How a tracker's ``info["checkpoint"]`` starts when it set its checkpoint aside and started afresh."""
STATE_UNWRITABLE = ("state folder full", "state folder unwritable")
"""How a service's ``info["error"]`` starts when it cannot write its state."""

CAMERA_KEYS = (
    "frames_in",
    "frames_detected",
    "frames_gate_skipped",
    "frames_dropped",
    "frames_tracked",
    "lost",
    "unique",
    "latency_ms",
    "inference_ms",
    "events",
)


def object_events(cameras) -> dict[str, int]:
    """``new`` and ``end`` events of every camera (CameraStats) together, and how many objects
    have no end yet: each object (fused across cameras or not) has one of each, wherever they fell."""
    new = sum(c.events.get("new", 0) for c in cameras)
    end = sum(c.events.get("end", 0) for c in cameras)
    return {"new": new, "end": end, "without_end": new - end}


def unique_total(cameras) -> dict[str, int]:
    """Unique objects per label over every camera's summary: the tracker counts a fused object
    for the camera that saw it first only, so the sum counts it once."""
    total: dict[str, int] = {}
    for c in cameras:
        for label, n in c.get("unique", {}).items():
            total[label] = total.get(label, 0) + n
    return dict(sorted(total.items()))


def detector_totals(services: list[dict]) -> dict[str, dict[str, int]]:
    """Every detector instance's three counts, summed by camera (``ALL_CAMERAS``: not split)."""
    out: dict[str, dict[str, int]] = {}
    for svc in services:
        if svc.get("service") != "detector":
            continue
        for quantity, by_camera in detector_counts(svc.get("counters", {})).items():
            into = out.setdefault(quantity, {})
            for camera, n in by_camera.items():
                into[camera] = into.get(camera, 0) + n
    return out


def frame_counts(camera_id: str, cam: dict, detectors: dict[str, dict[str, int]], only_camera: bool) -> dict:
    """A camera's three counts and its losses (detector_counts.camera_split), with the frames the
    camera never sent counted against its end of stream."""
    split = camera_split(camera_id, cam, detectors, only_camera)
    frames_in = cam.get("frames_in", 0)
    expected = cam["end_of_stream_seq"] + 1 if cam.get("end_of_stream_seq") is not None else frames_in
    split["lost"] = {"frame": expected - frames_in, **{k: v for k, v in split["lost"].items() if k != "frame"}}
    return split


def checkpoint_problem(note: str) -> str | None:
    """The tracker's ``info["checkpoint"]`` (``"corrupt: <reason>; counts restarted at frame N"``,
    ``"unknown version 7 (...); counts restarted at frame N"``) in the summary's words
    (``"checkpoint was corrupt: counts restarted at frame N; <reason>"``); None for a note that
    lost nothing (``"migrated from version 1"``)."""
    if not note.startswith(CHECKPOINT_LOST):
        return None
    head, sep, tail = note.rpartition("; counts restarted")
    restarted = f"counts restarted{tail}" if sep else "counts restarted"
    head = head if sep else note
    if head.startswith("corrupt"):
        what, reason = "corrupt", head.partition(":")[2].strip()
    else:
        words = head.split()
        what, reason = "of " + " ".join(words[:3]), " ".join(words[3:])
    return f"checkpoint was {what}: {restarted}" + (f"; {reason}" if reason else "")


def state_problems(service: str, instance: str, info) -> list[str]:
    """What one service's Status ``info`` says went wrong with its state; [] when nothing did."""
    out = []
    lost = checkpoint_problem(str(info.get("checkpoint", "")))
    if lost is not None:
        out.append(f"{service} {instance}: {lost}" if service != "tracker" else lost)
    error = str(info.get("error", ""))
    if error.startswith(STATE_UNWRITABLE):
        out.append(f"{error} ({service} {instance})")
    return out


class StateProblems:
    """Every state problem any service has reported during the run, in the order first seen:
    kept, since a restarted service's later Status may no longer say it."""

    def __init__(self) -> None:
        self.found: dict[str, None] = {}

    def note(self, statuses) -> list[str]:
        """Add what ``statuses`` (Status messages) say; returns all found so far."""
        for status in statuses:
            for problem in state_problems(status.service, status.instance, status.info):
                self.found.setdefault(problem, None)
        return list(self.found)


def build_summary(snapshot: dict, objects: dict[str, int], problems: list[str]) -> dict:
    """The summary of a finite run: each camera's counts, objects over every camera, the unique
    count across cameras, and the ``problems`` that make it incomplete whatever it counted."""
    detectors = detector_totals(snapshot.get("services", []))
    cams = snapshot.get("cameras", {})
    per_camera = {}
    for cid, c in cams.items():
        merged = {**c, **frame_counts(cid, c, detectors, len(cams) == 1)}
        per_camera[cid] = {k: merged[k] for k in CAMERA_KEYS if k in merged}
    return {
        "cameras": per_camera,
        "objects": objects,
        "unique": unique_total(per_camera.values()),
        "problems": problems,
        "zones": {"zones": snapshot.get("zones", {}), "lines": snapshot.get("lines", {})},
    }


def summary_lines(summary: dict) -> list[str]:
    """What the monitor prints at the end of a finite run: a line per camera, one for the objects
    and one per problem."""
    lines = []
    for cid, c in summary["cameras"].items():
        lines.append(
            f"summary {cid}: frames in {c.get('frames_in')}, detected {c.get('frames_detected')},"
            f" tracked {c.get('frames_tracked')}, gate-skipped {c.get('frames_gate_skipped')},"
            f" dropped {c.get('frames_dropped')}, lost {c.get('lost')}, unique {c.get('unique')},"
            f" e2e p50/p95/p99 ms {c.get('latency_ms', {}).get('tracks', {})}"
        )
    objects = summary["objects"]
    lines.append(
        f"summary: unique {summary['unique']} across cameras; objects new {objects['new']},"
        f" end {objects['end']}, without an end {objects['without_end']}"
    )
    lines += zone_lines(summary.get("zones", {}))
    lines += [f"summary: {problem}" for problem in summary.get("problems", [])]
    return lines


def _per_label(counts: dict) -> str:
    return ", ".join(f"{label}={n}" for label, n in counts.items()) or "0"


def zone_lines(zones: dict) -> list[str]:
    """One summary line per zone (entered, occupancy at the end) and per line (crossed in, out)."""
    out = [
        f"summary zone {name} ({z.get('camera') or z.get('frame') or '-'}): entered {_per_label(z['entered'])};"
        f" occupancy at the end {_per_label(z['occupancy'])}"
        for name, z in zones.get("zones", {}).items()
    ]
    out += [
        f"summary line {name} ({ln.get('camera') or ln.get('frame') or '-'}): crossed in {_per_label(ln['in'])};"
        f" out {_per_label(ln['out'])}"
        for name, ln in zones.get("lines", {}).items()
    ]
    return out
