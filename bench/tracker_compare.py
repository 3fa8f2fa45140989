"""Our ByteTracker against supervision's ByteTrack and Roboflow `trackers` peers.

Same detections for everyone (every det.txt row, scores down to 0.01; each tracker
splits high/low by its own thresholds), same TrackEval scoring (services.tracker.mot),
MOT17-02/04/05 half-val + TUD-Campus (full; its Faster R-CNN never saw it).
Peers run with their documented defaults and frame_rate set from seqinfo.ini
(TUD: 30, the harness default). BoT-SORT runs without CMC: there are no images.
Update rates time only the update() calls, repeated interleaved; median reported.

    python bench/tracker_compare.py [--reps 5] [--per-seq] [--only ours]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from services.tracker import mot  # noqa: E402
from services.tracker.byte_tracker import ByteTracker, TrackerConfig  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "mot"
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--per-seq", action="store_true")
    ap.add_argument("--only", nargs="*", default=list(PEERS))
    args = ap.parse_args(argv)
    seqs = load()
    names = [n for n in PEERS if n in args.only]
    inputs = {(n, s[0]): _inputs(s[1], s[3], PEERS[n](s[2])[1]) for n in names for s in seqs}
    n_frames = sum(len(s[3]) for s in seqs)
    results, rates = {}, {n: [] for n in names}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for rep in range(args.reps):  # interleaved: each rep runs every tracker once
            for n in names:
                total = 0.0
                for s in seqs:
                    rows, spent = run_once(PEERS[n], s, inputs[(n, s[0])])
                    total += spent
                    if rep == 0:
                        results[(n, s[0])] = mot.evaluate(s[4], rows, s[3])
                rates[n].append(n_frames / total)
    print(f"{len(seqs)} sequences ({', '.join(s[0] for s in seqs)}), {n_frames} frames, "
          f"{args.reps} interleaved reps, median update rate")
    head = f"{'tracker':<20}{'MOTA':>7}{'IDF1':>7}{'HOTA':>7}{'IDSW':>6}{'FP':>7}{'FN':>7}{'frames/s':>10}"
    print(head)
    med = {n: statistics.median(rates[n]) for n in names}
    for n in names:
        m = mot.combine([results[(n, s[0])] for s in seqs]).metrics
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
