"""Our ByteTracker against supervision's ByteTrack and Roboflow `trackers` peers.

Same detections for everyone (every det.txt row, scores down to 0.01; each tracker
splits high/low by its own thresholds), same TrackEval scoring (services.tracker.mot),
MOT17-02/04/05 half-val + TUD-Campus (full; its Faster R-CNN never saw it).
Peers run with their documented defaults and frame_rate set from seqinfo.ini
(TUD: 30, the harness default). BoT-SORT runs without CMC: there are no images.
Update rates time only the update() calls, repeated interleaved; median reported.

    python -m bench.tracker [--reps 5] [--per-seq] [--only ours]   (the detailed table)
    python -m bench --only tracker                                   (rows of the suite)
"""
from __future__ import annotations

import argparse
import statistics
import time
import warnings

import numpy as np

from bench.common import Row, assets_dir
from services.tracker import mot
from services.tracker.byte_tracker import ByteTracker, TrackerConfig

DATA = assets_dir() / "mot"
SEQS = [("MOT17-02", True), ("MOT17-04", True), ("MOT17-05", True), ("TUD-Campus", False)]


def _ours(fps):
    t = ByteTracker(TrackerConfig())

    def step(d, stamp_ns):
        out = t.update(d.boxes, d.scores, d.class_ids, stamp_ns)
        return out.track_id, out.box
    return step, None


def _sv_bytetrack(fps):
    import supervision as sv
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = sv.ByteTrack(frame_rate=fps)

    def step(d, stamp_ns):
        r = t.update_with_detections(d)
        return r.tracker_id, r.xyxy
    return step, "sv"


def _rf(cls_name, **kw):
    def make(fps):
        import trackers
        t = getattr(trackers, cls_name)(frame_rate=fps, **kw)

        def step(d, stamp_ns):
            r = t.update(d)
            keep = r.tracker_id >= 0
            return r.tracker_id[keep] + 1, r.xyxy[keep]
        return step, "sv"
    return make


PEERS = {
    "ours": _ours,
    "sv.ByteTrack": _sv_bytetrack,
    "trackers.ByteTrack": _rf("ByteTrackTracker"),
    "trackers.OC-SORT": _rf("OCSORTTracker"),
    "trackers.BoT-SORT": _rf("BoTSORTTracker", enable_cmc=False),
}


def load():
    seqs = []
    for name, half in SEQS:
        d = DATA / name
        dets = mot.read_detections(d / "det.txt")
        info = mot.find_seqinfo(d / "det.txt")
        fps, n = ((mot.read_seqinfo(info).frame_rate, mot.read_seqinfo(info).seq_length)
                  if info else (30.0, max(dets)))
        frames = list(mot.half_val_frames(n) if half else range(1, n + 1))
        seqs.append((name, dets, fps, frames, mot.read_gt(d / "gt.txt")))
    return seqs


def _inputs(dets, frames, kind):
    empty = mot.FrameDetections(np.empty((0, 4)), np.empty(0), np.empty(0, np.int64))
    items = [dets.get(f, empty) for f in frames]
    if kind != "sv":
        return items
    import supervision as sv
    return [sv.Detections(xyxy=d.boxes.astype(np.float32), confidence=d.scores.astype(np.float32),
                          class_id=d.class_ids.astype(int)) for d in items]


def run_once(make, seq, inputs):
    name, dets, fps, frames, gt = seq
    step, _ = make(fps)
    spent, chunks = 0.0, []
    for f, d in zip(frames, inputs):
        t0 = time.perf_counter()
        ids, boxes = step(d, round(f * 1e9 / fps))
        spent += time.perf_counter() - t0
        if len(ids):
            chunks.append(np.column_stack([np.full(len(ids), f), ids, boxes[:, :2],
                                           boxes[:, 2:] - boxes[:, :2]]))
    rows = np.concatenate(chunks) if chunks else np.empty((0, 6))
    return rows, spent


def measure(reps: int, names: list[str]):
    """Scores (first rep) and interleaved update rates of each tracker over all sequences."""
    seqs = load()
    inputs = {(n, s[0]): _inputs(s[1], s[3], PEERS[n](s[2])[1]) for n in names for s in seqs}
    n_frames = sum(len(s[3]) for s in seqs)
    results, rates = {}, {n: [] for n in names}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for rep in range(reps):  # interleaved: each rep runs every tracker once
            for n in names:
                total = 0.0
                for s in seqs:
                    rows, spent = run_once(PEERS[n], s, inputs[(n, s[0])])
                    total += spent
                    if rep == 0:
                        results[(n, s[0])] = mot.evaluate(s[4], rows, s[3])
                rates[n].append(n_frames / total)
    combined = {n: mot.combine([results[(n, s[0])] for s in seqs]).metrics for n in names}
    return seqs, results, combined, rates, n_frames


def run(quick: bool = False) -> list[Row]:
    names = list(PEERS)
    seqs, _, combined, rates, n_frames = measure(2 if quick else 5, names)
    med = {n: statistics.median(rates[n]) for n in names}
    peers = [n for n in names if n != "ours"]
    note = (f"{', '.join(s[0] for s in seqs)} (MOT17 half-val), {n_frames} frames, TrackEval; "
            "peers: supervision 0.30.9 ByteTrack, trackers ByteTrack/OC-SORT/BoT-SORT")
    rows = []
    for metric in ("MOTA", "IDF1", "HOTA"):
        best = max(peers, key=lambda n: getattr(combined[n], metric))
        ours, theirs = 100 * getattr(combined["ours"], metric), 100 * getattr(combined[best], metric)
        rows.append(Row("tracker", f"{metric} vs best peer", ours, theirs, best, "%",
                        target="> every peer", met=ours > theirs, note=note if metric == "MOTA" else "",
                        samples={n: round(100 * getattr(combined[n], metric), 2) for n in names}))
    fewest = min(peers, key=lambda n: combined[n].IDSW)
    rows.append(Row("tracker", "ID switches vs fewest of a peer", combined["ours"].IDSW, combined[fewest].IDSW,
                    fewest, "", samples={n: combined[n].IDSW for n in names}))
    fastest = max(peers, key=med.get)
    rows.append(Row("tracker", "update rate vs fastest peer", med["ours"], med[fastest], fastest, "frames/s",
                    target=">= 2x", met=med["ours"] >= 2 * med[fastest],
                    samples={n: [round(v) for v in rates[n]] for n in names}))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--per-seq", action="store_true")
    ap.add_argument("--only", nargs="*", default=list(PEERS))
    args = ap.parse_args(argv)
    names = [n for n in PEERS if n in args.only]
    seqs, results, combined, rates, n_frames = measure(args.reps, names)
    print(f"{len(seqs)} sequences ({', '.join(s[0] for s in seqs)}), {n_frames} frames, "
          f"{args.reps} interleaved reps, median update rate")
    head = f"{'tracker':<20}{'MOTA':>7}{'IDF1':>7}{'HOTA':>7}{'IDSW':>6}{'FP':>7}{'FN':>7}{'frames/s':>10}"
    print(head)
    med = {n: statistics.median(rates[n]) for n in names}
    for n in names:
        m = combined[n]
        print(f"{n:<20}{100*m.MOTA:7.2f}{100*m.IDF1:7.2f}{100*m.HOTA:7.2f}{m.IDSW:6d}"
              f"{m.FP:7d}{m.FN:7d}{med[n]:10,.0f}")
        if args.per_seq:
            for s in seqs:
                m = results[(n, s[0])].metrics
                print(f"  {s[0]:<18}{100*m.MOTA:7.2f}{100*m.IDF1:7.2f}{100*m.HOTA:7.2f}"
                      f"{m.IDSW:6d}{m.FP:7d}{m.FN:7d}")
    peers = [n for n in names if n != "ours"]
    if "ours" in names and peers:
        fastest = max(peers, key=med.get)
        print(f"update-rate ratio ours / fastest peer ({fastest}): {med['ours'] / med[fastest]:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
