"""Our ByteTracker against supervision's ByteTrack and Roboflow `trackers` peers.

Same detections for everyone (every det.txt row, scores down to 0.01; each tracker
splits high/low by its own thresholds), same TrackEval scoring (services.mot.track_mot),
MOT17-02/04/05 half-val + TUD-Campus (full; its Faster R-CNN never saw it), each at its
true frame rate (seqinfo.ini; TUD 25 fps). Three conditions: every frame, and every 2nd
and every 3rd frame kept (``track-mot --stride``): our tracker gets the true time stamps,
the peers (whose buffers count frames) get frame_rate / K. One default parameter set for
us, documented defaults for the peers; BoT-SORT runs without CMC: there are no images.
Update rates: CPU time of this thread (``time.thread_time``, so other processes on a loaded
machine count less than in wall time) over the update() calls of a whole sequence, replayed
until each run holds ``MIN_CPU_S``; every tracker runs once per rep, in alternating order,
per (stride, sequence); the median rate per tracker is compared with the fastest peer's on
that (stride, sequence), and the target is met on the slowest of them all.

    python -m bench.tracker [--reps 5] [--per-seq] [--only ours ...]   (the detailed table)
    python -m bench --only tracker                                       (rows of the suite)
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import numpy as np

from bench.common import Row, assets_dir
from services.mot import track_mot as mot
from services.tracker.byte_tracker import ByteTracker, TrackerConfig

DATA = assets_dir() / "mot"
SEQS = [("MOT17-02", True), ("MOT17-04", True), ("MOT17-05", True), ("TUD-Campus", False)]
STRIDES = (1, 2, 3)
MIN_CPU_S = 0.05  # a run replays its sequence until it has cost this much CPU
PEER_NOTE = "peers: supervision 0.30.9 ByteTrack, trackers ByteTrack/OC-SORT/BoT-SORT (no CMC)"


def _ours(fps):
    t = ByteTracker(TrackerConfig())

    def step(d, stamp_ns):
        out = t.update(d.boxes, d.scores, d.class_ids, stamp_ns)
        return out.track_id, out.box

    return step


def _sv_bytetrack(fps):
    import supervision as sv

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = sv.ByteTrack(frame_rate=round(fps))

    def step(d, stamp_ns):
        r = t.update_with_detections(d)
        return r.tracker_id, r.xyxy

    return step


def _rf(cls_name, **kw):
    def make(fps):
        import trackers

        t = getattr(trackers, cls_name)(frame_rate=fps, **kw)

        def step(d, stamp_ns):
            r = t.update(d)
            keep = r.tracker_id >= 0
            return r.tracker_id[keep] + 1, r.xyxy[keep]

        return step

    return make


PEERS = {  # name -> (factory(frame_rate), input kind)
    "ours": (_ours, "mot"),
    "sv.ByteTrack": (_sv_bytetrack, "sv"),
    "trackers.ByteTrack": (_rf("ByteTrackTracker"), "sv"),
    "trackers.OC-SORT": (_rf("OCSORTTracker"), "sv"),
    "trackers.BoT-SORT": (_rf("BoTSORTTracker", enable_cmc=False), "sv"),
}


def load():
    seqs = []
    for name, half in SEQS:
        det = DATA / name / "det.txt"
        dets = mot.read_detections(det)
        info = mot.find_seqinfo(det)
        n = mot.read_seqinfo(info).seq_length if info else max(dets)
        frames = list(mot.half_val_frames(n) if half else range(1, n + 1))
        seqs.append((name, dets, mot.sequence_fps(det), frames, mot.read_gt(DATA / name / "gt.txt")))
    return seqs


def _inputs(dets, frames, kind):
    empty = mot.FrameDetections(np.empty((0, 4)), np.empty(0), np.empty(0, np.int64))
    items = [dets.get(f, empty) for f in frames]
    if kind != "sv":
        return items
    import supervision as sv

    return [
        sv.Detections(
            xyxy=d.boxes.astype(np.float32), confidence=d.scores.astype(np.float32), class_id=d.class_ids.astype(int)
        )
        for d in items
    ]


def run_once(make, fps, frames, inputs):
    """Track ``frames`` (stamps at their true times); the result rows (MOT format)."""
    step = make(fps)
    chunks = []
    for f, d in zip(frames, inputs):
        ids, boxes = step(d, round(f * 1e9 / fps))
        if len(ids):
            chunks.append(np.column_stack([np.full(len(ids), f), ids, boxes[:, :2], boxes[:, 2:] - boxes[:, :2]]))
    return np.concatenate(chunks) if chunks else np.empty((0, 6))


def update_rate(make, fps, frames, inputs, min_cpu_s: float = MIN_CPU_S) -> float:
    """Updates per CPU second of this thread: a fresh tracker per pass over ``frames``, passes
    repeated until ``min_cpu_s`` is spent (a 71-frame sequence is a few ms, too short to time
    alone). Only the loop of update() calls is timed; building a tracker is not."""
    stamps = [round(f * 1e9 / fps) for f in frames]
    spent, n = 0.0, 0
    clock = time.thread_time
    while spent < min_cpu_s:
        step = make(fps)
        t0 = clock()
        for d, stamp_ns in zip(inputs, stamps):
            step(d, stamp_ns)
        spent += clock() - t0
        n += len(frames)
    return n / spent


def measure(reps: int, names: list[str]):
    """Scores per (tracker, stride, sequence) and update rates per (tracker, stride, sequence).

    Returns (seqs, results, combined, rates): results[(name, k, seq)] is an EvalResult,
    combined[(name, k)] the Metrics over all sequences, rates[(name, k, seq)] updates per CPU
    second, one per rep.
    """
    seqs = load()
    results, rates = {}, {(n, k, s[0]): [] for n in names for k in STRIDES for s in seqs}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for k in STRIDES:
            for name, dets, fps, frames, gt in seqs:
                kept = frames[::k]
                # ours gets true stamps at any stride; the peers count frames, so they are
                # told the rate they are fed at
                runs = {
                    n: (PEERS[n][0], fps if n == "ours" else fps / k, _inputs(dets, kept, PEERS[n][1])) for n in names
                }
                for n, (make, step_fps, inputs) in runs.items():
                    results[(n, k, name)] = mot.evaluate(gt, run_once(make, step_fps, kept, inputs), kept)
                for rep in range(reps):  # interleaved: each rep runs every tracker once
                    for n in names if rep % 2 == 0 else reversed(names):
                        make, step_fps, inputs = runs[n]
                        rates[(n, k, name)].append(update_rate(make, step_fps, kept, inputs))
    combined = {(n, k): mot.combine([results[(n, k, s[0])] for s in seqs]).metrics for n in names for k in STRIDES}
    return seqs, results, combined, rates


def _speed(seqs, rates, peers, k: int):
    """Per sequence at stride ``k``: (ours, fastest peer, its name) median rates."""
    out = {}
    for s in seqs:
        med = {n: statistics.median(rates[(n, k, s[0])]) for n in ["ours", *peers]}
        fastest = max(peers, key=med.get)
        out[s[0]] = (med["ours"], med[fastest], fastest)
    return out


def run(quick: bool = False) -> list[Row]:
    names = list(PEERS)
    peers = names[1:]
    seqs, _, combined, rates = measure(3 if quick else 5, names)
    note = (
        f"{', '.join(s[0] for s in seqs)} (MOT17 half-val) at true rates "
        f"({', '.join(f'{s[2]:g}' for s in seqs)} fps), TrackEval; {PEER_NOTE}"
    )
    rows = []
    for k in STRIDES:
        cond = "every frame" if k == 1 else f"every {k}{'nd' if k == 2 else 'rd'} frame"
        for metric in ("MOTA", "IDF1", "HOTA"):
            best = max(peers, key=lambda n: getattr(combined[(n, k)], metric))
            ours = 100 * getattr(combined[("ours", k)], metric)
            theirs = 100 * getattr(combined[(best, k)], metric)
            rows.append(
                Row(
                    "tracker",
                    f"{metric} vs best peer, {cond}",
                    ours,
                    theirs,
                    best,
                    "%",
                    target="> every peer",
                    met=ours > theirs,
                    note=note if (k, metric) == (1, "MOTA") else "",
                    samples={n: round(100 * getattr(combined[(n, k)], metric), 2) for n in names},
                )
            )
    fewest = min(peers, key=lambda n: combined[(n, 1)].IDSW)
    rows.append(
        Row(
            "tracker",
            "ID switches vs fewest of a peer, every frame",
            combined[("ours", 1)].IDSW,
            combined[(fewest, 1)].IDSW,
            fewest,
            "",
            samples={n: combined[(n, 1)].IDSW for n in names},
        )
    )
    for k in STRIDES:
        speed = _speed(seqs, rates, peers, k)
        worst = min(speed, key=lambda s: speed[s][0] / speed[s][1])
        o, a, fastest = speed[worst]
        cond = "every frame" if k == 1 else f"every {k}{'nd' if k == 2 else 'rd'} frame"
        rows.append(
            Row(
                "tracker",
                f"update rate vs fastest peer, {cond}, slowest sequence ({worst})",
                o,
                a,
                fastest,
                "updates/CPU s",
                target=">= 2x on every sequence",
                met=o >= 2 * a,
                note="CPU time of the thread, median of interleaved reps" if k == 1 else "",
                samples={
                    s: {"ours": round(v[0]), v[2]: round(v[1]), "ratio": round(v[0] / v[1], 2)}
                    for s, v in speed.items()
                },
            )
        )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--per-seq", action="store_true")
    ap.add_argument("--only", nargs="*", default=list(PEERS))
    args = ap.parse_args(argv)
    names = [n for n in PEERS if n in args.only]
    seqs, results, combined, rates = measure(args.reps, names)
    print(
        f"{len(seqs)} sequences ({', '.join(f'{s[0]} @ {s[2]:g} fps' for s in seqs)}), "
        f"{sum(len(s[3]) for s in seqs)} frames; {args.reps} interleaved reps"
    )
    for k in STRIDES:
        print(f"\nevery {k} frame(s):" if k > 1 else "\nevery frame:")
        print(f"{'tracker':<20}{'MOTA':>7}{'IDF1':>7}{'HOTA':>7}{'IDSW':>6}{'FP':>7}{'FN':>7}")
        for n in names:
            m = combined[(n, k)]
            print(f"{n:<20}{100 * m.MOTA:7.2f}{100 * m.IDF1:7.2f}{100 * m.HOTA:7.2f}{m.IDSW:6d}{m.FP:7d}{m.FN:7d}")
            if args.per_seq:
                for s in seqs:
                    m = results[(n, k, s[0])].metrics
                    print(
                        f"  {s[0]:<18}{100 * m.MOTA:7.2f}{100 * m.IDF1:7.2f}{100 * m.HOTA:7.2f}"
                        f"{m.IDSW:6d}{m.FP:7d}{m.FN:7d}"
                    )
    peers = [n for n in names if n != "ours"]
    ratios = []
    for k in STRIDES:
        print(f"\nupdate rate, updates per CPU second, every {k} frame(s), median of {args.reps}:")
        for s in seqs:
            print(f"  {s[0]:<12}" + "".join(f"{n}={statistics.median(rates[(n, k, s[0])]):,.0f}  " for n in names))
        if "ours" in names and peers:
            for s, (o, a, fastest) in _speed(seqs, rates, peers, k).items():
                print(f"  ratio ours / fastest peer on {s}: {o / a:.2f}x ({fastest})")
                ratios.append((o / a, s, k))
    if ratios:
        r, s, k = min(ratios)
        print(f"\nslowest: {r:.2f}x on {s}, every {k} frame(s) (target >= 2x everywhere)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
