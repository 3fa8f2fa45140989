"""MOTChallenge scoring with TrackEval's metrics, on in-memory arrays (no directory layout).

Scoring follows TrackEval's MotChallenge2DBox preprocessing: result boxes matched (IoU >=
0.5, Hungarian) to distractor ground truth (classes 2, 7, 8, 12) are dropped, then only
pedestrian (class 1) gt with consider-flag 1 is scored; MOT15 ground truth has no classes.
The metrics are TrackEval's HOTA, CLEAR and Identity classes (public API);
tests/tracker/test_mot.py checks whole results against TrackEval's own evaluator.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GroundTruth:
    """A MOTChallenge gt.txt."""

    rows: np.ndarray  # (K, 8) frame, id, x, y, w, h, consider-flag, class
    mot15: bool  # no class column: every row is a pedestrian


__all__ = ["DISTRACTORS", "EvalResult", "Metrics", "MotError", "box_iou_xywh", "combine", "evaluate", "format_table"]

DISTRACTORS = (2, 7, 8, 12)


class MotError(Exception):
    """Bad input; the CLI prints it as one line and exits 2."""


@dataclass(frozen=True)
class Metrics:
    """TrackEval's scores of one sequence, or of several combined."""

    HOTA: float
    DetA: float
    AssA: float
    MOTA: float
    MOTP: float
    IDF1: float
    IDSW: int
    FP: int
    FN: int
    TP: int
    Frag: int
    MT: int
    ML: int
    gt_dets: int
    gt_ids: int
    tracker_dets: int
    tracker_ids: int


def _by_frame(rows: np.ndarray, frames: Sequence[int]) -> list[np.ndarray]:
    rows = rows[np.isin(rows[:, 0], np.asarray(frames))]
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    idx = np.searchsorted(rows[:, 0], np.asarray(frames, float))
    ends = np.searchsorted(rows[:, 0], np.asarray(frames, float), side="right")
    return [rows[a:b] for a, b in zip(idx, ends)]


def _relabel(ids: list[np.ndarray]) -> tuple[list[np.ndarray], int]:
    uniq = np.unique(np.concatenate(ids)) if ids else np.empty(0)
    return [np.searchsorted(uniq, i).astype(int) for i in ids], len(uniq)


def _trackeval():
    try:
        import trackeval
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise MotError(f"scoring needs the 'trackeval' package ({e})") from None
    quiet = {"PRINT_CONFIG": False}
    return (trackeval.metrics.HOTA(quiet), trackeval.metrics.CLEAR(quiet), trackeval.metrics.Identity(quiet))


_EPS = np.finfo(float).eps


def box_iou_xywh(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of x, y, w, h boxes as TrackEval computes it: 0 where either box or
    the union has no area."""
    a1, b1 = a[:, :2] + a[:, 2:4], b[:, :2] + b[:, 2:4]
    iw = np.minimum(a1[:, None, 0], b1[None, :, 0]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a1[:, None, 1], b1[None, :, 1]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.maximum(iw, 0) * np.maximum(ih, 0)
    area_a, area_b = a[:, 2] * a[:, 3], b[:, 2] * b[:, 3]
    union = area_a[:, None] + area_b[None, :] - inter
    inter[(area_a <= _EPS)[:, None] | (area_b <= _EPS)[None, :] | (union <= _EPS)] = 0
    return inter / np.where(union <= _EPS, 1.0, union)


@dataclass(frozen=True)
class EvalResult:
    """A sequence's metrics, with TrackEval's raw results for combining."""

    metrics: Metrics
    raw: dict  # TrackEval's per-metric result dicts, for combine()


def evaluate(gt: GroundTruth, results: np.ndarray, frames: Sequence[int]) -> EvalResult:
    """Score result rows (frame, id, x, y, w, h, ...) against gt on ``frames``."""
    from scipy.optimize import linear_sum_assignment

    metrics = _trackeval()
    frames = list(frames)
    gt_t, tr_t = _by_frame(gt.rows, frames), _by_frame(np.asarray(results)[:, :6], frames)
    gt_ids, tr_ids, sims = [], [], []
    for g, r in zip(gt_t, tr_t):
        sim = box_iou_xywh(g[:, 2:6], r[:, 2:6])
        if not gt.mot15 and len(g) and len(r):
            ms = np.where(sim >= 0.5 - np.finfo(float).eps, sim, 0.0)
            mr, mc = linear_sum_assignment(-ms)
            ok = ms[mr, mc] > np.finfo(float).eps
            drop = mc[ok][np.isin(g[mr[ok], 7], DISTRACTORS)]
            r, sim = np.delete(r, drop, 0), np.delete(sim, drop, 1)
        keep = (g[:, 6] != 0) & (g[:, 7] == 1)
        gt_ids.append(g[keep, 1].astype(int))
        tr_ids.append(r[:, 1].astype(int))
        sims.append(sim[keep])
    gt_ids, n_gt = _relabel(gt_ids)
    tr_ids, n_tr = _relabel(tr_ids)
    data = {
        "num_timesteps": len(frames),
        "num_gt_ids": n_gt,
        "num_tracker_ids": n_tr,
        "num_gt_dets": sum(map(len, gt_ids)),
        "num_tracker_dets": sum(map(len, tr_ids)),
        "gt_ids": gt_ids,
        "tracker_ids": tr_ids,
        "similarity_scores": sims,
    }
    raw = {m.get_name(): m.eval_sequence(data) for m in metrics}
    raw["_counts"] = {k: data[k] for k in ("num_gt_dets", "num_gt_ids", "num_tracker_dets", "num_tracker_ids")}
    return EvalResult(_metrics(raw), raw)


def combine(results: Sequence[EvalResult]) -> EvalResult:
    """TrackEval's sequence combination (sums counts, re-derives ratios)."""
    metrics = _trackeval()
    per = {i: r.raw for i, r in enumerate(results)}
    raw = {m.get_name(): m.combine_sequences({i: p[m.get_name()] for i, p in per.items()}) for m in metrics}
    raw["_counts"] = {k: sum(p["_counts"][k] for p in per.values()) for k in results[0].raw["_counts"]}
    return EvalResult(_metrics(raw), raw)


def _metrics(raw: dict) -> Metrics:
    h, c, i, n = raw["HOTA"], raw["CLEAR"], raw["Identity"], raw["_counts"]
    return Metrics(
        HOTA=float(np.mean(h["HOTA"])),
        DetA=float(np.mean(h["DetA"])),
        AssA=float(np.mean(h["AssA"])),
        MOTA=float(c["MOTA"]),
        MOTP=float(c["MOTP"]),
        IDF1=float(i["IDF1"]),
        IDSW=int(c["IDSW"]),
        FP=int(c["CLR_FP"]),
        FN=int(c["CLR_FN"]),
        TP=int(c["CLR_TP"]),
        Frag=int(c["Frag"]),
        MT=int(c["MT"]),
        ML=int(c["ML"]),
        gt_dets=n["num_gt_dets"],
        gt_ids=n["num_gt_ids"],
        tracker_dets=n["num_tracker_dets"],
        tracker_ids=n["num_tracker_ids"],
    )


def format_table(rows: Sequence[tuple[str, Metrics]]) -> str:
    """A fixed-width text table, a row a sequence: HOTA, MOTA and IDF1 in percent, IDSW, FP, FN
    and the tracker's ids."""
    head = f"{'sequence':<14}{'HOTA':>7}{'MOTA':>7}{'IDF1':>7}{'IDSW':>6}{'FP':>7}{'FN':>7}{'IDs':>6}"
    body = [
        f"{n:<14}{100 * m.HOTA:7.2f}{100 * m.MOTA:7.2f}{100 * m.IDF1:7.2f}{m.IDSW:6d}"
        f"{m.FP:7d}{m.FN:7d}{m.tracker_ids:6d}"
        for n, m in rows
    ]
    return "\n".join([head, *body])
