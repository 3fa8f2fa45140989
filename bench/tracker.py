"""Our ByteTracker against supervision's ByteTrack and Roboflow `trackers` peers, on the
sequences its defaults were chosen on (tuned-on) and on conditions it never saw (held-out).

Same detections for everyone (every det.txt row, scores down to 0.01; each tracker splits
high/low by its own thresholds), same TrackEval scoring (services.mot.track_mot),
MOT17-02/04/05 half-val + TUD-Campus (full), each at its true frame rate, every frame and
every 2nd and 3rd frame kept: our tracker gets the true time stamps, the peers (whose
buffers count frames) get frame_rate / K. One default parameter set for us, documented
defaults for the peers; BoT-SORT runs without CMC: there are no images.

* **tuned-on**: the four sequences as shipped (where our defaults were chosen).
* **held-out**: the same sequences under ``services.mot.heldout.CONDITIONS`` (a smooth random
  pan and zoom of every box, ground truth included; frames dropped at random; detections
  jittered and thinned), fixed seeds, never used to choose a default.
* ``--features``: each tracker feature added since 7e9ee9e, with and without, on both, and
  the leave-one-sequence-out choice of each (chosen on three sequences as shipped, scored on
  the fourth under every held-out condition).

Update rates: CPU time of this thread (``time.thread_time``) over the update() calls of a
whole sequence as shipped, replayed until each run holds ``MIN_CPU_S``; every tracker runs
once per rep, in alternating order, per (stride, sequence); the median rate is compared
with the fastest peer's on that (stride, sequence); the target is met on the slowest.

    python -m bench.tracker [--reps 5] [--per-seq] [--only ours ...] [--features]
    python -m bench --only tracker                                       (rows of the suite)
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings
from dataclasses import replace

import numpy as np

from bench.common import Row, assets_dir
from services.mot import track_mot as mot
from services.mot.heldout import CONDITIONS, Sequence
from services.tracker.byte_tracker import ByteTracker, TrackerConfig

DATA = assets_dir() / "mot"
SEQS = [("MOT17-02", True), ("MOT17-04", True), ("MOT17-05", True), ("TUD-Campus", False)]
STRIDES = (1, 2, 3)
SHIPPED = "as shipped"
MIN_CPU_S = 0.05  # a run replays its sequence until it has cost this much CPU
PEER_NOTE = "peers: supervision 0.30.9 ByteTrack, trackers ByteTrack/OC-SORT/BoT-SORT (no CMC)"
# Each feature added since 7e9ee9e (and the clear-sighting rule of #28): (on, off) settings.
FEATURES: dict[str, tuple[dict, dict]] = {
    "buffered IoU for new tracks (9fc6f89)": ({"gate_sigma": 1.0}, {"gate_sigma": 0.0}),
    "rate-tuned defaults (3058a72)": (
        {"accel_std": 0.5, "lost_buffer_s": 1.5},
        {"accel_std": 1.03, "lost_buffer_s": 1.0},
    ),
    "persistence rule (df054c7, 4f3f492)": ({"persistence": True}, {"persistence": False}),
    "ego-motion compensation": ({"ego_motion_min": 3}, {"ego_motion_min": 0}),
    "clear-sighting rule (#28)": ({"clear_hits": 3}, {"clear_hits": 0}),
}


def feature_on(config: TrackerConfig, feature: str) -> bool:
    on, _ = FEATURES[feature]
    return all(getattr(config, k) == v for k, v in on.items())


def _ours(config: TrackerConfig | None = None):
    def make(fps):
        t = ByteTracker(config or TrackerConfig())

        def step(d, stamp_ns):
            out = t.update(d.boxes, d.scores, d.class_ids, stamp_ns)
            return out.track_id, out.box

        return step

    return make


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
    "ours": (_ours(), "mot"),
    "sv.ByteTrack": (_sv_bytetrack, "sv"),
    "trackers.ByteTrack": (_rf("ByteTrackTracker"), "sv"),
    "trackers.OC-SORT": (_rf("OCSORTTracker"), "sv"),
    "trackers.BoT-SORT": (_rf("BoTSORTTracker", enable_cmc=False), "sv"),
}


def load() -> list[Sequence]:
    seqs = []
    for name, half in SEQS:
        det = DATA / name / "det.txt"
        dets = mot.read_detections(det)
        path = mot.find_seqinfo(det)
        info = mot.read_seqinfo(path) if path else None
        n = info.seq_length if info else max(dets)
        frames = list(mot.half_val_frames(n) if half else range(1, n + 1))
        extent = np.concatenate([d.boxes[:, 2:] for d in dets.values()]).max(axis=0)
        w, h = (info.im_width, info.im_height) if info and info.im_width else (float(extent[0]), float(extent[1]))
        seqs.append(Sequence(name, dets, mot.sequence_fps(det), frames, mot.read_gt(DATA / name / "gt.txt"), w, h))
    return seqs


def conditions(seqs: list[Sequence], held_out: bool = True) -> dict[str, list[Sequence]]:
    """The sequences as shipped and, with ``held_out``, under each held-out condition."""
    out = {SHIPPED: seqs}
    if held_out:
        for c, (name, derive) in enumerate(CONDITIONS.items()):
            out[name] = [derive(s, 1000 * c + i) for i, s in enumerate(seqs)]
    return out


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


def score(make, kind: str, seq: Sequence, k: int, peer: bool):
    """EvalResult of one tracker on one sequence at stride ``k``; the peers are told the
    rate they are fed at (they count frames), ours gets true stamps."""
    kept = seq.frames[::k]
    fps = seq.fps / k if peer else seq.fps
    return mot.evaluate(seq.gt, run_once(make, fps, kept, _inputs(seq.dets, kept, kind)), kept)


def update_rate(make, fps, frames, inputs, min_cpu_s: float = MIN_CPU_S) -> float:
    """Updates per CPU second of this thread: a fresh tracker per pass over ``frames``, passes
    repeated until ``min_cpu_s`` is spent. Only the loop of update() calls is timed."""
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


def measure(reps: int, names: list[str], held_out: bool = True):
    """Returns (seqs, results, rates): results[(name, condition, k, seq)] is an EvalResult,
    rates[(name, k, seq)] updates per CPU second on the sequences as shipped, one per rep."""
    seqs = load()
    results = {}
    rates: dict[tuple, list[float]] = {(n, k, s.name): [] for n in names for k in STRIDES for s in seqs}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for cond, derived in conditions(seqs, held_out).items():
            for k in STRIDES:
                for s in derived:
                    for n in names:
                        results[(n, cond, k, s.name)] = score(*PEERS[n], s, k, n != "ours")
        for k in STRIDES:
            for s in seqs:
                kept = s.frames[::k]
                runs = {n: (PEERS[n][0], s.fps if n == "ours" else s.fps / k, _inputs(s.dets, kept, PEERS[n][1]))
                        for n in names}  # fmt: skip
                for rep in range(reps):  # interleaved: each rep runs every tracker once
                    for n in names if rep % 2 == 0 else reversed(names):
                        make, step_fps, inputs = runs[n]
                        rates[(n, k, s.name)].append(update_rate(make, step_fps, kept, inputs))
    return seqs, results, rates


def combined(results, name: str, conds: list[str], ks=STRIDES, seqs: list[str] | None = None):
    """Metrics of ``name`` over the given conditions, strides and sequences together."""
    keys = [key for key in results if key[0] == name and key[1] in conds and key[2] in ks]
    return mot.combine([results[key] for key in keys if seqs is None or key[3] in seqs]).metrics


def _speed(seqs, rates, peers, k: int):
    """Per sequence at stride ``k``: (ours, fastest peer, its name) median rates."""
    out = {}
    for s in seqs:
        med = {n: statistics.median(rates[(n, k, s.name)]) for n in ["ours", *peers]}
        fastest = max(peers, key=lambda n: med[n])
        out[s.name] = (med["ours"], med[fastest], fastest)
    return out


def hostile_ms() -> dict[str, float]:
    """The slowest of 3 updates (thread CPU ms) on Detections of 2048 boxes (#26): each box its
    own class on a grid, each its own class piled on one spot, one class piled on one spot."""
    i = np.arange(2048)
    grid = np.column_stack([30.0 * (i % 64), 50.0 * (i // 64), 30.0 * (i % 64) + 20, 50.0 * (i // 64) + 40])
    pile = np.column_stack([100 + 0.01 * i, 100 + 0.01 * i, 150 + 0.01 * i, 200 + 0.01 * i])
    cases = {"own class, grid": (grid, i), "own class, pile": (pile, i), "one class, pile": (pile, 0 * i)}
    out = {}
    for name, (boxes, classes) in cases.items():
        t, worst = ByteTracker(), 0.0
        for k in range(3):
            t0 = time.thread_time()
            t.update(boxes, np.full(2048, 0.9), classes, k * 33_333_333)
            worst = max(worst, time.thread_time() - t0)
        out[name] = round(worst * 1e3, 1)
    return out


def _cond_name(k: int) -> str:
    return "every frame" if k == 1 else f"every {k}{'nd' if k == 2 else 'rd'} frame"


def _score_rows(results, names, peers, conds, label):
    rows = []
    for k in STRIDES:
        for metric in ("MOTA", "IDF1", "HOTA"):
            value = {n: 100 * getattr(combined(results, n, conds, (k,)), metric) for n in names}
            best = max(peers, key=lambda n: value[n])
            rows.append(
                Row("tracker", f"{label}: {metric} vs best peer, {_cond_name(k)}", value["ours"], value[best], best,
                    "%", target="> every peer", met=value["ours"] > value[best],
                    samples={n: round(v, 2) for n, v in value.items()})
            )  # fmt: skip
    idsw = {n: combined(results, n, conds, (1,)).IDSW for n in names}
    fewest = min(peers, key=lambda n: idsw[n])
    rows.append(
        Row("tracker", f"{label}: ID switches vs fewest of a peer, every frame", idsw["ours"], idsw[fewest], fewest,
            "", samples=idsw)
    )  # fmt: skip
    return rows


def run(quick: bool = False) -> list[Row]:
    names = list(PEERS)
    peers = names[1:]
    seqs, results, rates = measure(3 if quick else 5, names)
    held = [c for c in CONDITIONS]
    rows = _score_rows(results, names, peers, [SHIPPED], "tuned-on") + _score_rows(
        results, names, peers, held, "held-out"
    )
    rows[0].note = (
        f"{', '.join(s.name for s in seqs)} (MOT17 half-val) at true rates; held-out: {', '.join(held)}; "
        f"TrackEval; {PEER_NOTE}"
    )
    for k in STRIDES:
        speed = _speed(seqs, rates, peers, k)
        worst = min(speed, key=lambda s: speed[s][0] / speed[s][1])
        o, a, fastest = speed[worst]
        rows.append(
            Row("tracker", f"update rate vs fastest peer, {_cond_name(k)}, slowest sequence ({worst})", o, a, fastest,
                "updates/CPU s", target=">= 2x on every sequence", met=o >= 2 * a,
                note="CPU time of the thread, median of interleaved reps" if k == 1 else "",
                samples={s: {"ours": round(v[0]), v[2]: round(v[1]), "ratio": round(v[0] / v[1], 2)}
                         for s, v in speed.items()})
        )  # fmt: skip
    hostile = hostile_ms()
    worst_ms = max(hostile.values())
    rows.append(
        Row("tracker", "slowest update, 3 Detections of 2048 boxes", worst_ms, None, "", "ms", target="<= 100 ms",
            met=worst_ms <= 100, samples=hostile)
    )  # fmt: skip
    return rows


# -- features: each with and without, and the leave-one-sequence-out choice ------------------
def _variant(results, seqs_by_cond, label: str, config: TrackerConfig) -> None:
    """Score ``config`` under every condition, stride and sequence into results[(label, ...)]."""
    make = _ours(config)
    for cond, derived in seqs_by_cond.items():
        for k in STRIDES:
            for s in derived:
                results[(label, cond, k, s.name)] = score(make, "mot", s, k, False)


def _flipped(flips) -> TrackerConfig:
    """The defaults with each feature in ``flips`` turned the other way."""
    default, settings = TrackerConfig(), {}
    for feature in flips:
        on, off = FEATURES[feature]
        settings.update(off if feature_on(default, feature) else on)
    return replace(default, **settings)


def flip_label(feature: str) -> str:
    return f"{'without' if feature_on(TrackerConfig(), feature) else 'with'} {feature}"


def features(seqs: list[Sequence]):
    """results for the defaults and for each feature turned the other way, on every
    condition; and the leave-one-sequence-out runs: for each sequence, each feature is
    turned the other way only if that raises HOTA on the other three as shipped, and that
    choice is scored on the fourth."""
    by_cond = conditions(seqs)
    results: dict[tuple, object] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _variant(results, by_cond, "default", TrackerConfig())
        for feature in FEATURES:
            _variant(results, by_cond, flip_label(feature), _flipped([feature]))
        choices = {}
        for s in seqs:
            others = [o.name for o in seqs if o is not s]
            hota = {label: combined(results, label, [SHIPPED], seqs=others).HOTA
                    for label in ["default"] + [flip_label(f) for f in FEATURES]}  # fmt: skip
            flips = tuple(f for f in FEATURES if hota[flip_label(f)] > hota["default"])
            choices[s.name] = flips
            source = {0: "default", 1: flip_label(flips[0]) if flips else ""}.get(len(flips))
            make = _ours(_flipped(flips))
            for cond, derived in by_cond.items():
                for k in STRIDES:
                    one = next(d for d in derived if d.name == s.name)
                    key = (cond, k, s.name)
                    results[("leave-one-out", *key)] = (
                        results[(source, *key)] if source else score(make, "mot", one, k, False)
                    )
    return results, choices


def _print_features(seqs: list[Sequence]) -> None:
    results, choices = features(seqs)
    held = list(CONDITIONS)
    print("\nfeatures, with (default) and without; combined over 4 sequences x strides 1-3")
    print(f"{'variant':<48}{'tuned-on HOTA/MOTA/IDF1 IDSW':>32}{'held-out HOTA/MOTA/IDF1 IDSW':>32}")
    for label in ["default"] + [flip_label(f) for f in FEATURES] + ["leave-one-out"]:
        cells = []
        for conds in ([SHIPPED], held):
            m = combined(results, label, conds)
            cells.append(f"{100 * m.HOTA:6.2f} {100 * m.MOTA:6.2f} {100 * m.IDF1:6.2f} {m.IDSW:5d}")
        print(f"{label:<48}{cells[0]:>32}{cells[1]:>32}")
    for cond in held:
        print(f"  {cond}: " + "  ".join(
            f"{label.replace('without ', '-').replace('with ', '+')[:18]}="
            f"{100 * combined(results, label, [cond]).HOTA:.2f}"
            for label in ["default"] + [flip_label(f) for f in FEATURES]))  # fmt: skip
    for name, flips in choices.items():
        print(f"leave {name} out: chose {', '.join(flip_label(f) for f in flips) or 'the defaults'}")


def _print_scores(seqs, results, names, per_seq: bool) -> None:
    for label, conds in (("tuned-on (as shipped)", [SHIPPED]), ("held-out", list(CONDITIONS))):
        for k in STRIDES:
            print(f"\n{label}, {_cond_name(k)}:")
            print(f"{'tracker':<20}{'MOTA':>7}{'IDF1':>7}{'HOTA':>7}{'IDSW':>6}{'FP':>7}{'FN':>7}")
            for n in names:
                m = combined(results, n, conds, (k,))
                print(f"{n:<20}{100 * m.MOTA:7.2f}{100 * m.IDF1:7.2f}{100 * m.HOTA:7.2f}{m.IDSW:6d}{m.FP:7d}{m.FN:7d}")
                for s in seqs if per_seq else []:
                    m = combined(results, n, conds, (k,), [s.name])
                    print(f"  {s.name:<18}{100 * m.MOTA:7.2f}{100 * m.IDF1:7.2f}{100 * m.HOTA:7.2f}"
                          f"{m.IDSW:6d}{m.FP:7d}{m.FN:7d}")  # fmt: skip


def _print_rates(seqs, rates, names, reps: int) -> None:
    peers = [n for n in names if n != "ours"]
    ratios = []
    for k in STRIDES:
        print(f"\nupdate rate, updates per CPU second, {_cond_name(k)}, median of {reps}:")
        for s in seqs:
            print(f"  {s.name:<12}" + "".join(f"{n}={statistics.median(rates[(n, k, s.name)]):,.0f}  " for n in names))
        if "ours" in names and peers:
            for name, (o, a, fastest) in _speed(seqs, rates, peers, k).items():
                print(f"  ratio ours / fastest peer on {name}: {o / a:.2f}x ({fastest}; {1e6 / o:.0f} us an update)")
                ratios.append((o / a, name, k))
    if ratios:
        r, name, k = min(ratios)
        print(f"\nslowest: {r:.2f}x on {name}, every {k} frame(s) (target >= 2x everywhere)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--per-seq", action="store_true")
    ap.add_argument("--only", nargs="*", default=list(PEERS))
    ap.add_argument("--no-held-out", action="store_true", help="the sequences as shipped only")
    ap.add_argument("--features", action="store_true", help="the feature table and leave-one-out (ours only)")
    args = ap.parse_args(argv)
    if args.features:
        _print_features(load())
        return 0
    names = [n for n in PEERS if n in args.only]
    seqs, results, rates = measure(args.reps, names, not args.no_held_out)
    print(f"{len(seqs)} sequences ({', '.join(f'{s.name} @ {s.fps:g} fps' for s in seqs)}); {args.reps} reps")
    _print_scores(seqs, results, names, args.per_seq)
    _print_rates(seqs, rates, names, args.reps)
    print(f"\nslowest update on 3 hostile Detections of 2048 boxes (ms, target <= 100): {hostile_ms()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
