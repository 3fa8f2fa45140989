"""MOTChallenge I/O, evaluation (TrackEval) and the ``visionmesh track-mot`` command.

Scoring lives in evaluate.py (re-exported here). MOT15 ground truth (10 columns:
world x, y, z after the flag, e.g. TUD) has no classes: every row with flag 1 is a
pedestrian; MOT16/17 has 9 (class, visibility).

``--half-val`` is the ByteTrack/OC-SORT/BoT-SORT protocol: the tracker sees and
is scored on frames N//2+2 .. N only. ``--stride K`` keeps every K-th of those
frames, with their true time stamps (a camera at 1/K of the rate), and scores
those frames only.
"""

from __future__ import annotations

import argparse
import configparser
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.mot.evaluate import (
    DISTRACTORS,
    EvalResult,
    GroundTruth,
    Metrics,
    MotError,
    box_iou_xywh,
    combine,
    evaluate,
    format_table,
)
from services.tracker.byte_tracker import ByteTracker, TrackerConfig
from shared.settings import UsageError

__all__ = [
    "DISTRACTORS",
    "GT_FORMATS",
    "EvalResult",
    "FrameDetections",
    "GroundTruth",
    "Metrics",
    "MotError",
    "SeqInfo",
    "SequenceRun",
    "add_arguments",
    "box_iou_xywh",
    "combine",
    "evaluate",
    "find_seqinfo",
    "format_table",
    "half_val_frames",
    "read_detections",
    "read_gt",
    "read_seqinfo",
    "run",
    "sequence_fps",
    "track_sequence",
    "write_results",
]

GT_FORMATS = ("auto", "mot15", "mot16")
# Frame rates of MOT15 sequences from MOTChallenge's own seqinfo.ini files, for copies
# that ship without one (the SORT repository's TUD-Campus, for instance).
MOT15_FPS = {
    "TUD-Campus": 25.0,
    "TUD-Stadtmitte": 25.0,
    "ETH-Bahnhof": 14.0,
    "ETH-Sunnyday": 14.0,
    "ETH-Pedcross2": 14.0,
    "KITTI-13": 10.0,
    "KITTI-17": 10.0,
    "PETS09-S2L1": 7.0,
    "ADL-Rundle-6": 30.0,
    "ADL-Rundle-8": 30.0,
    "Venice-2": 30.0,
}


@dataclass(frozen=True)
class FrameDetections:
    """One frame's detections from a MOTChallenge det.txt."""

    boxes: np.ndarray  # (N, 4) x1 y1 x2 y2
    scores: np.ndarray  # (N,)
    class_ids: np.ndarray  # (N,) int, 0 for MOT files (one class)


@dataclass(frozen=True)
class SeqInfo:
    """A sequence's seqinfo.ini."""

    name: str
    frame_rate: float
    seq_length: int
    im_width: int = 0
    im_height: int = 0


@dataclass(frozen=True)
class SequenceRun:
    """The tracker's output on one sequence (MOTChallenge rows) and the time it took."""

    rows: np.ndarray  # (K, 6) frame, id, x, y, w, h
    update_s: float  # time spent inside tracker.update only
    updates: int

    @property
    def fps(self) -> float:
        """Tracker updates a second (inf where no time was measured)."""
        return self.updates / self.update_s if self.update_s > 0 else float("inf")


def _load_table(path: Path, min_cols: int) -> np.ndarray:
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise MotError(f"cannot read {path}: {e.strerror or e}") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        return np.empty((0, min_cols))
    try:
        rows = np.loadtxt(lines, delimiter=",", ndmin=2)
    except ValueError as e:
        raise MotError(f"{path}: not a MOTChallenge text file ({e})") from None
    if rows.shape[1] < min_cols:
        raise MotError(f"{path}: expected at least {min_cols} comma-separated columns")
    return rows


def read_detections(path: str | Path) -> dict[int, FrameDetections]:
    """det.txt (frame, id, x, y, w, h, score, ...) -> {frame: FrameDetections}."""
    rows = _load_table(Path(path), 7)
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    frames, starts = np.unique(rows[:, 0].astype(np.int64), return_index=True)
    out = {}
    for f, chunk in zip(frames.tolist(), np.split(rows, starts[1:])):
        xy, wh = chunk[:, 2:4], chunk[:, 4:6]
        out[f] = FrameDetections(np.concatenate([xy, xy + wh], 1), chunk[:, 6].copy(), np.zeros(len(chunk), np.int64))
    return out


def read_seqinfo(path: str | Path) -> SeqInfo:
    """A MOTChallenge seqinfo.ini; MotError where it is unreadable or lacks a field."""
    cp = configparser.ConfigParser()
    try:
        if not cp.read(path):
            raise MotError(f"cannot read {path}")
        s = cp["Sequence"]
        return SeqInfo(
            s.get("name", Path(path).parent.name),
            float(s["frameRate"]),
            int(s["seqLength"]),
            int(s.get("imWidth", 0)),
            int(s.get("imHeight", 0)),
        )
    except (KeyError, ValueError, configparser.Error) as e:
        raise MotError(f"{path}: bad seqinfo.ini ({e})") from None


def find_seqinfo(det_path: str | Path) -> Path | None:
    """seqinfo.ini beside det.txt, or one level up (the MOTChallenge det/ layout)."""
    d = Path(det_path).resolve().parent
    for cand in (d / "seqinfo.ini", d.parent / "seqinfo.ini"):
        if cand.is_file():
            return cand
    return None


def _find_gt(det_path: Path) -> Path | None:
    d = det_path.resolve().parent
    for cand in (d / "gt.txt", d.parent / "gt" / "gt.txt"):
        if cand.is_file():
            return cand
    return None


def _seq_name(det_path: Path) -> str:
    d = det_path.resolve().parent
    return d.parent.name if d.name == "det" else d.name


def read_gt(path: str | Path, fmt: str = "auto") -> GroundTruth:
    """Ground truth in one of ``GT_FORMATS``.

    ``mot16`` (MOT16/17/20): frame, id, x, y, w, h, flag, class, visibility (9 columns).
    ``mot15``: frame, id, x, y, w, h, flag, world x, y, z (10 columns; -1 where there are
    no world coordinates): no class, every row is a pedestrian. ``auto`` takes 10 or more
    columns, or 7, for MOT15 and 8 or 9 for MOT16.
    """
    if fmt not in GT_FORMATS:
        raise MotError(f"gt format {fmt!r}: expected one of {', '.join(GT_FORMATS)}")
    rows = _load_table(Path(path), 7)
    mot15 = fmt == "mot15" or (fmt == "auto" and rows.shape[1] not in (8, 9))
    if not mot15 and rows.shape[1] < 8:
        raise MotError(f"{path}: MOT16 ground truth needs a class column (8th)")
    cls = np.ones(len(rows)) if mot15 else rows[:, 7]
    return GroundTruth(np.column_stack([rows[:, :7], cls]), mot15)


def sequence_fps(det_path: str | Path, default: float = 30.0) -> float:
    """The sequence's true frame rate: seqinfo.ini, else MOTChallenge's for a known MOT15
    sequence, else ``default``."""
    info = find_seqinfo(det_path)
    if info is not None:
        return read_seqinfo(info).frame_rate
    return MOT15_FPS.get(_seq_name(Path(det_path)), default)


def write_results(path: str | Path, rows: np.ndarray) -> None:
    """MOTChallenge results: frame,id,x,y,w,h,1,-1,-1,-1."""
    rows = np.asarray(rows).reshape(-1, 6)
    lines = [f"{int(r[0])},{int(r[1])},{r[2]:.2f},{r[3]:.2f},{r[4]:.2f},{r[5]:.2f},1,-1,-1,-1\n" for r in rows.tolist()]
    Path(path).write_text("".join(lines))


def half_val_frames(n_frames: int) -> range:
    """The frames (1-based) that the MOT17 half-val protocol tracks and scores in a sequence of
    ``n_frames``: ``N//2 + 2`` to ``N``."""
    return range(n_frames // 2 + 2, n_frames + 1)


_NO_DETS = FrameDetections(np.empty((0, 4)), np.empty(0), np.empty(0, np.int64))


def track_sequence(
    dets: dict[int, FrameDetections], fps: float, frames: Sequence[int], config: TrackerConfig | None = None
) -> SequenceRun:
    """Run a fresh tracker over ``frames`` with stamp_ns = frame / fps (true time stamps,
    whatever frames are skipped). The update rate it reports is of the update() calls alone."""
    tracker, chunks, spent = ByteTracker(config or TrackerConfig()), [], 0.0
    clock = time.perf_counter
    for f in frames:
        d = dets.get(f, _NO_DETS)
        t0 = clock()
        out = tracker.update(d.boxes, d.scores, d.class_ids, round(f * 1e9 / fps))
        spent += clock() - t0
        if len(out):  # every reported row: tracked, and coasting over a detector miss
            b = out.box
            chunks.append(np.column_stack([np.full(len(b), f), out.track_id, b[:, :2], b[:, 2:] - b[:, :2]]))
    rows = np.concatenate(chunks) if chunks else np.empty((0, 6))
    return SequenceRun(rows, spent, len(frames))


# -- CLI ---------------------------------------------------------------------------
_FLAGS = {
    "track_high": float,
    "track_low": float,
    "new_track": float,
    "match_iou": float,
    "low_match_iou": float,
    "tentative_match_iou": float,
    "min_hits": int,
    "lost_buffer_s": float,
    "persist_score": float,
    "persist_s": float,
    "ego_motion_min": int,
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``visionmesh mot`` command line."""
    parser.add_argument(
        "det", nargs="+", type=Path, metavar="DET.txt", help="MOTChallenge detections (frame,id,x,y,w,h,score,...)"
    )
    parser.add_argument(
        "--fps",
        type=float,
        help="frame rate (default: seqinfo.ini beside DET, else MOTChallenge's rate for a known MOT15 sequence)",
    )
    parser.add_argument("--default-fps", type=float, default=30.0, help="frame rate when neither is known (default 30)")
    parser.add_argument(
        "--stride",
        type=int,
        default=1,
        metavar="K",
        help="keep every K-th frame, with its true time stamp; score those frames",
    )
    parser.add_argument(
        "--gt-format",
        choices=GT_FORMATS,
        default="auto",
        help="ground truth columns: mot15 (world x,y,z), mot16 (class, visibility); "
        "auto: 10 columns are MOT15, 9 MOT16",
    )
    parser.add_argument("--out", type=Path, help="results: DIR (one <sequence>.txt each) or, for one input, FILE.txt")
    parser.add_argument("--gt", type=Path, help="ground truth to score against (one input)")
    parser.add_argument("--score", action="store_true", help="score against gt.txt beside DET")
    parser.add_argument(
        "--half-val", action="store_true", help="track and score frames N//2+2..N only (MOT17 half-val)"
    )
    defaults = TrackerConfig()
    for name, kind in _FLAGS.items():
        parser.add_argument(
            "--" + name.replace("_", "-"),
            type=kind,
            default=getattr(defaults, name),
            help=f"(default {getattr(defaults, name)})",
        )
    parser.add_argument("--no-fuse-score", action="store_true", help="plain IoU in stage 1")
    parser.add_argument("--output-box", choices=("filtered", "detection"), default=defaults.output_box)


def run(args: argparse.Namespace) -> int:
    """``visionmesh track-mot``: its exit status; a MotError or OSError is a UsageError (one line,
    exit 2)."""
    try:
        return _run(args)
    except MotError as e:
        raise UsageError(str(e)) from None
    except OSError as e:  # e.g. --out in a read-only place
        raise UsageError(f"{e.filename or ''}: {e.strerror or e}") from None


def _config(args: argparse.Namespace) -> TrackerConfig:
    try:
        return TrackerConfig(
            **{k: getattr(args, k) for k in _FLAGS}, fuse_score=not args.no_fuse_score, output_box=args.output_box
        )
    except ValueError as e:
        raise MotError(f"bad tracker settings: {e}") from None


def _out_dir(args: argparse.Namespace, n_inputs: int) -> Path | None:
    """The folder results go to (None: the one FILE.txt of --out, or no --out); the flags checked."""
    if args.gt and n_inputs > 1:
        raise MotError("--gt needs exactly one DET.txt (use --score for gt.txt beside each)")
    if (args.fps is not None and args.fps <= 0) or args.default_fps <= 0:
        raise MotError("frame rate must be positive")
    if args.stride < 1:
        raise MotError("--stride must be at least 1")
    if args.out is None:
        return None
    if args.out.is_dir() or args.out.suffix == "":
        args.out.mkdir(parents=True, exist_ok=True)
        return args.out
    if n_inputs > 1:
        raise MotError(f"--out {args.out}: several inputs need a directory")
    return None


def _ground_truth(args: argparse.Namespace, path: Path) -> GroundTruth | None:
    gt_path = args.gt or (_find_gt(path) if args.score else None)
    if args.score and gt_path is None:
        raise MotError(f"{path}: --score but no gt.txt beside it")
    if gt_path is not None and not Path(gt_path).is_file():
        raise MotError(f"{gt_path}: no such file")
    return read_gt(gt_path, args.gt_format) if gt_path else None


def _frames_of(args: argparse.Namespace, path: Path, dets: dict, gt: GroundTruth | None) -> Sequence[int]:
    info_path = find_seqinfo(path)
    if info_path:
        n = read_seqinfo(info_path).seq_length
    else:
        n = int(max([max(dets, default=0)] + ([int(gt.rows[:, 0].max())] if gt and len(gt.rows) else [])))
    return (half_val_frames(n) if args.half_val else range(1, n + 1))[:: args.stride]


def _run(args: argparse.Namespace) -> int:
    config, dets_paths = _config(args), list(args.det)
    out_dir = _out_dir(args, len(dets_paths))
    scored, total_s, total_n = [], 0.0, 0
    for path in dets_paths:
        if not path.is_file():
            raise MotError(f"{path}: no such file")
        dets = read_detections(path)
        fps = args.fps or sequence_fps(path, args.default_fps)
        gt = _ground_truth(args, path)
        frames = _frames_of(args, path, dets, gt)
        res = track_sequence(dets, fps, frames, config)
        total_s, total_n = total_s + res.update_s, total_n + res.updates
        name = _seq_name(path)
        rate = f"{fps:g} fps" + (f" / {args.stride}" if args.stride > 1 else "")
        print(
            f"{name}: {res.updates} frames @ {rate}, {len(np.unique(res.rows[:, 1]))} "
            f"tracks, core update rate {res.fps:,.0f} frames/s"
        )
        if args.out is not None:
            write_results(out_dir / f"{name}.txt" if out_dir else args.out, res.rows)
        if gt is not None:
            scored.append((name, evaluate(gt, res.rows, frames)))
    if len(dets_paths) > 1:
        print(f"all: core update rate {total_n / max(total_s, 1e-12):,.0f} frames/s")
    if scored:
        rows = [(n, r.metrics) for n, r in scored]
        if len(scored) > 1:
            rows.append(("COMBINED", combine([r for _, r in scored]).metrics))
        print(format_table(rows))
    return 0
