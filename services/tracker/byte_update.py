"""One ByteTracker update as a single compiled (numba) call: the algorithm itself.

Why compiled: on a sparse scene (TUD-Campus, ~5 boxes a frame) a numpy version spends its
~250 us per update on ~100 small array operations and ~180 Python calls, not on
arithmetic. One call into machine code removes that fixed cost (bench/tracker.py measures
it against the peers). byte_tracker.py holds the state between calls, the checkpoints and
the output; what this step does, and where it differs from ByteTrack, is documented there.

Tracks are rows of the arrays in ``Tracks`` (byte_tracker.TRACK_FIELDS order); ``step``
returns new arrays where rows were added or dropped and changes the others in place.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
from numba import njit

from .kalman import MEAS, initiate_rows, predict_rows, update_rows
from .matching import assign, iou_and_ioa, padded_iou, xywh_to_xyxy

TENTATIVE, TRACKED, LOST = 0, 1, 2

# positions in the parameter vector (byte_tracker.params_of builds it from TrackerConfig)
(
    TRACK_HIGH,
    TRACK_LOW,
    NEW_TRACK,
    PERSIST_SCORE,
    PERSIST_S,
    PERSIST_RATIO,
    PERSIST_GAP_S,
    MATCH_IOU,
    LOW_MATCH_IOU,
    TENTATIVE_MATCH_IOU,
    RELABEL_IOU,
    DUPLICATE_IOU,
    FUSE_SCORE,
    GATE_SIGMA,
    LOW_RESCUES_LOST,
    MIN_HITS,
    LOST_BUFFER_S,
    COAST_S,
    COAST_IOA,
    EGO_MOTION_MIN,
    PAN_SHIFT,
    DETECTION_BOX,
) = range(22)
N_PARAMS = 22


def _drop_cache_if_callees_changed() -> None:
    """numba keys a cached function by its own file only (a documented limitation), so an
    edit of kalman.py or matching.py would leave the cached ``step`` with their old code
    compiled in. A digest of those files kept beside the cache drops it when they change."""
    here = Path(__file__).parent
    digest = hashlib.sha256(b"".join((here / f).read_bytes() for f in ("kalman.py", "matching.py"))).hexdigest()
    cache, marker = here / "__pycache__", here / "__pycache__" / "byte_update.callees"
    try:
        if marker.read_text() == digest:
            return
    except OSError:
        pass
    # numba's own folder for it: beside the code, or NUMBA_CACHE_DIR mirroring the code's path
    folders = [cache] + ([Path(os.environ["NUMBA_CACHE_DIR"])] if os.environ.get("NUMBA_CACHE_DIR") else [])
    try:
        for folder in folders:
            for f in folder.rglob("byte_update.*.nb[ic]"):
                f.unlink()
        cache.mkdir(exist_ok=True)
        marker.write_text(digest)
    except OSError:  # a read-only install: its cache was built from the files it ships
        pass


_drop_cache_if_callees_changed()


@njit(cache=True, nogil=True)
def valid(boxes, scores, class_ids, track_low):
    """The detections that take part: score > track_low, a finite box of positive size."""
    ok = np.empty(len(scores), np.bool_)
    for i in range(len(scores)):
        b = boxes[i]
        ok[i] = (
            scores[i] > track_low and b[2] > b[0] and b[3] > b[1] and np.isfinite(b).all() and np.isfinite(scores[i])
        )
    if ok.all():
        return boxes, scores, class_ids
    return boxes[ok], scores[ok], class_ids[ok]


@njit(cache=True, nogil=True)
def _take(t, idx):
    """Rows ``idx`` of every track array."""
    return (
        t[0][idx], t[1][idx], t[2][idx], t[3][idx], t[4][idx], t[5][idx], t[6][idx], t[7][idx],
        t[8][idx], t[9][idx], t[10][idx], t[11][idx], t[12][idx], t[13][idx], t[14][idx],
    )  # fmt: skip


@njit(cache=True, nogil=True)
def _stage(track_mask, det_mask, sim, min_sim, matched, free_det):
    """Optimal matching of unmatched tracks in ``track_mask`` to free detections in
    ``det_mask`` at similarity >= min_sim; marks both as taken. Returns (rows, detections)."""
    de = np.nonzero(det_mask & free_det)[0]
    if not len(de):  # free detections run out first on sparse scenes: test them first
        return np.empty(0, np.int64), np.empty(0, np.int64)
    tr = np.nonzero(track_mask & ~matched)[0]
    if not len(tr):
        return np.empty(0, np.int64), np.empty(0, np.int64)
    cost = np.empty((len(tr), len(de)))
    for a in range(len(tr)):
        for b in range(len(de)):
            cost[a, b] = 1.0 - sim[tr[a], de[b]]
    r, k = assign(cost, 1.0 - min_sim)
    r, k = tr[r], de[k]
    matched[r] = True
    free_det[k] = False
    return r, k


@njit(cache=True, nogil=True)
def _overlaps(mean, P, state, cls, boxes, class_ids, gated, gate_sigma, q):
    """IoU of every predicted track box with every detection, tentative tracks' boxes grown
    by ``gate_sigma`` position stds beyond a measurement's (their velocity is unknown);
    0 across classes when ``gated``."""
    pad = np.zeros((len(mean), 2))
    if gate_sigma > 0:
        for i in range(len(mean)):
            if state[i] == TENTATIVE:
                for k in range(2):
                    meas = (q[MEAS] * mean[i, 2 + k]) ** 2
                    pad[i, k] = gate_sigma * np.sqrt(max(P[i, 0, k] - meas, 0.0))
    iou = padded_iou(xywh_to_xyxy(mean), boxes, pad)
    if gated:
        for i in range(len(mean)):
            for j in range(len(boxes)):
                if cls[i] != class_ids[j]:
                    iou[i, j] = 0.0
    return iou, pad


@njit(cache=True, nogil=True)
def _similarity(iou, scores, fuse):
    if not fuse:
        return iou
    return iou * scores.reshape(1, -1)


@njit(cache=True, nogil=True)
def _median(x):
    s = np.sort(x)
    return (s[(len(s) - 1) // 2] + s[len(s) // 2]) / 2


@njit(cache=True, nogil=True)
def _camera_shift(t, boxes, scores, class_ids, gated, iou, pad, sim, m1, matched, free_det, p, q):
    """Camera motion: the median stage-1 innovation of tracked tracks is the image shift no
    velocity predicted (a pan, a shake; ~0 for a static camera). Everything still unmatched
    is shifted by it and stage 1 gets a second go; a shift well beyond detection noise is a
    pan and moves the tracks matched at once too, so no velocity learns the camera's motion.
    Returns stage 1's matches, the second go included, and the similarity from then on."""
    mean, state = t[0], t[3]
    rows, dets = m1
    steady_sel = state[rows] == TRACKED
    steady, steady_dets = rows[steady_sel], dets[steady_sel]
    confirmed_left = (state != TENTATIVE) & ~matched
    if p[EGO_MOTION_MIN] == 0 or len(steady) < p[EGO_MOTION_MIN] or not confirmed_left.any():
        return m1, sim
    b = boxes[steady_dets]
    dx = _median((b[:, 0] + b[:, 2]) / 2 - mean[steady, 0])
    dy = _median((b[:, 1] + b[:, 3]) / 2 - mean[steady, 1])
    rest = np.nonzero(~matched)[0]
    mean[rest, 0] += dx
    mean[rest, 1] += dy
    w, h = mean[steady, 2].sum() / len(steady), mean[steady, 3].sum() / len(steady)  # mean box size
    if abs(dx) > p[PAN_SHIFT] * w or abs(dy) > p[PAN_SHIFT] * h:
        mean[rows, 0] += dx
        mean[rows, 1] += dy
    if not free_det.any():  # no later stage can match: skip the new overlaps
        return m1, sim
    again = padded_iou(xywh_to_xyxy(mean[rest]), boxes, pad[rest])
    for a in range(len(rest)):
        for j in range(len(boxes)):
            iou[rest[a], j] = 0.0 if gated and t[13][rest[a]] != class_ids[j] else again[a, j]
    sim2 = _similarity(iou, scores, p[FUSE_SCORE] > 0)
    r2, k2 = _stage(state != TENTATIVE, scores >= p[TRACK_HIGH], sim2, p[MATCH_IOU], matched, free_det)
    return (np.concatenate((rows, r2)), np.concatenate((dets, k2))), sim2


@njit(cache=True, nogil=True)
def _apply(t, rows, cols, boxes, scores, det_col, stamp_ns, p, q):
    """Step 6: each matched track takes its detection (Kalman update, hits, scores, votes)."""
    state, hits, last, score, peak, total, strong, det, votes = t[3], t[4], t[6], t[7], t[8], t[9], t[10], t[11], t[12]
    update_rows(t[0], t[1], rows, boxes[cols], q)
    for n in range(len(rows)):
        r, k = rows[n], cols[n]
        sc = scores[k]
        if state[r] != TENTATIVE:
            state[r] = TRACKED
        hits[r] += 1
        last[r] = stamp_ns
        score[r], peak[r] = sc, max(peak[r], sc)
        total[r] += sc
        if strong[r] > 0:
            strong[r] += 1 if sc >= p[TRACK_HIGH] else 0
        else:
            strong[r] = 1 if sc >= p[NEW_TRACK] else 0
        det[r] = boxes[k]
        votes[r, det_col[k]] += 1


@njit(cache=True, nogil=True)
def _relabel(t, rows, class_of_col):
    """After a cross-class match the majority vote may change; ties keep the current label."""
    votes, cls = t[12], t[13]
    for r in rows:
        v = votes[r].copy()
        v[np.nonzero(class_of_col == cls[r])[0][0]] += 0.5
        cls[r] = class_of_col[np.argmax(v)]


@njit(cache=True, nogil=True)
def _settle(t, tentative, matched, stamp_ns, prev_ns, updates, next_id, p):
    """Step 7: unmatched tracked -> lost; tentative ones are confirmed by a high score or by
    persistence, and die when missed for longer than persist_gap_s. Returns (tracks, next id,
    ids confirmed)."""
    tid, state, hits, first, last, total, strong, born = t[2], t[3], t[4], t[5], t[6], t[9], t[10], t[14]
    state[(state == TRACKED) & ~matched] = LOST
    if not tentative.any():
        return t, next_id, np.empty(0, np.int64)
    steady = hits >= p[PERSIST_RATIO] * (updates - born + 1)
    # (one that scored new_track is ByteTrack's tentative track: its first miss ends it); a
    # single missed update is always forgiven, whatever the rate
    gap = (stamp_ns - last <= p[PERSIST_GAP_S] * 1e9) | (last >= prev_ns)
    keep = ~tentative | matched | (gap & (strong == 0))
    persisted = (
        steady & (hits >= p[MIN_HITS]) & (stamp_ns - first >= p[PERSIST_S] * 1e9) & (total >= p[PERSIST_SCORE] * hits)
    )
    promote = np.nonzero(tentative & matched & ((strong >= p[MIN_HITS]) | persisted))[0]
    new_ids = np.arange(next_id, next_id + len(promote))
    tid[promote] = new_ids
    state[promote] = TRACKED
    if not keep.all():
        t = _take(t, np.nonzero(keep)[0])
    return t, next_id + len(promote), new_ids


@njit(cache=True, nogil=True)
def _born(t, boxes, scores, class_ids, det_col, stamp_ns, updates, p, q):
    """Step 8: tentative tracks from the detections nobody took."""
    n = len(boxes)
    mean, P = initiate_rows(boxes, q)
    votes = np.zeros((n, t[12].shape[1]))
    for i in range(n):
        votes[i, det_col[i]] = 1.0
    stamps = np.full(n, stamp_ns, np.int64)
    cat = np.concatenate
    return (
        cat((t[0], mean)), cat((t[1], P)), cat((t[2], np.full(n, -1, np.int64))),
        cat((t[3], np.full(n, TENTATIVE, np.int8))), cat((t[4], np.ones(n, np.int64))),
        cat((t[5], stamps)), cat((t[6], stamps)), cat((t[7], scores)), cat((t[8], scores)),
        cat((t[9], scores)), cat((t[10], (scores >= p[NEW_TRACK]).astype(np.int64))), cat((t[11], boxes)),
        cat((t[12], votes)), cat((t[13], class_ids)), cat((t[14], np.full(n, updates, np.int64))),
    )  # fmt: skip


@njit(cache=True, nogil=True)
def _report(t, stamp_ns, p):
    """Step 9: the rows to report and their boxes. A lost track on top of a tracked one is a
    duplicate and the one followed for less time goes (ByteTrack's remove_duplicate_stracks);
    a confirmed track missed for at most coast_s is still reported while a tracked box covers
    coast_ioa of it (an occlusion, not a departure). Returns (tracks, ids dropped, rows, boxes)."""
    dropped = np.empty(0, np.int64)
    while True:
        mean, tid, state, first, last = t[0], t[2], t[3], t[5], t[6]
        boxes = xywh_to_xyxy(mean)
        tracked, lost = np.nonzero(state == TRACKED)[0], np.nonzero(state == LOST)[0]
        coast = (state == LOST) & (stamp_ns - last <= p[COAST_S] * 1e9)
        if len(lost) and len(tracked):
            iou, cover = iou_and_ioa(boxes[lost], boxes[tracked])
            li, ti = np.nonzero(iou > p[DUPLICATE_IOU])
            if len(li):  # rare: drop, then look again
                drop = np.zeros(len(tid), np.bool_)
                for a in range(len(li)):
                    lo, tr = lost[li[a]], tracked[ti[a]]
                    drop[tr if stamp_ns - first[tr] < stamp_ns - first[lo] else lo] = True
                dropped = np.concatenate((dropped, tid[drop]))
                t = _take(t, np.nonzero(~drop)[0])
                continue
            if p[COAST_IOA] > 0:
                for a in range(len(lost)):
                    if cover[a].max() < p[COAST_IOA]:
                        coast[lost[a]] = False
        elif p[COAST_IOA] > 0:
            coast[:] = False
        rows = np.nonzero((state == TRACKED) | coast)[0]
        box = boxes[rows]
        if p[DETECTION_BOX] > 0:
            for a in range(len(rows)):
                if state[rows[a]] == TRACKED:
                    box[a] = t[11][rows[a]]
        return t, dropped, rows, box


@njit(cache=True, nogil=True)
def step(t, boxes, scores, class_ids, det_col, class_of_col, stamp_ns, prev_ns, updates, next_id, p, q):
    """One update: valid detections (``valid``) at ``stamp_ns``, the previous stamp
    ``prev_ns``; ``det_col`` is each detection's column of the class votes and
    ``class_of_col`` the class of each column.

    Returns (tracks, next id, ids confirmed, confirmed ids removed, report) where report is
    (ids, classes, scores, boxes, velocities, stamps first seen, hits, states) of the
    tracks to report.
    """
    # Step 1: predict to this stamp (out-of-order or repeated: nothing moves); expire lost
    # tracks before association so a stale track is never revived.
    predict_rows(t[0], t[1], max(stamp_ns - prev_ns, 0) / 1e9, q)
    expired = (t[3] == LOST) & (stamp_ns - t[6] > p[LOST_BUFFER_S] * 1e9)
    removed = t[2][expired]
    if len(removed):
        t = _take(t, np.nonzero(~expired)[0])
    mean, P, state = t[0], t[1], t[3]
    gated = len(class_of_col) > 1  # classes never mix (nothing to gate while only one was seen)
    iou, pad = _overlaps(mean, P, state, t[13], boxes, class_ids, gated, p[GATE_SIGMA], q)
    sim = _similarity(iou, scores, p[FUSE_SCORE] > 0)
    high = scores >= p[TRACK_HIGH]
    free_det, matched = np.ones(len(boxes), np.bool_), np.zeros(len(state), np.bool_)
    # Step 2: confirmed tracks with high-score detections, then again after the camera shift.
    m1 = _stage(state != TENTATIVE, high, sim, p[MATCH_IOU], matched, free_det)
    m1, sim = _camera_shift(t, boxes, scores, class_ids, gated, iou, pad, sim, m1, matched, free_det, p, q)
    # Step 3: low-score detections rescue tracked tracks, and lost ones that never scored
    # high: a track confirmed by persistence is matched at its own confidence, or its first
    # miss would end it.
    rescued = state == TRACKED
    if p[LOW_RESCUES_LOST] > 0:
        rescued = rescued | ((state == LOST) & (t[8] < p[TRACK_HIGH]))
    m2 = _stage(rescued, ~high, iou, p[LOW_MATCH_IOU], matched, free_det)
    # Step 4: label flicker, same box, other class, the track found nothing of its own.
    m3 = (np.empty(0, np.int64), np.empty(0, np.int64))
    if p[RELABEL_IOU] <= 1.0 and gated:
        raw = padded_iou(xywh_to_xyxy(mean), boxes, np.zeros((len(mean), 2)))
        strict = np.where(raw >= p[RELABEL_IOU], raw, 0.0)
        m3 = _stage(state == TRACKED, high, strict, p[RELABEL_IOU], matched, free_det)
    # Step 5: tentative tracks take what is left, high-score first, then the rest.
    tentative = state == TENTATIVE
    m4 = _stage(tentative, high, sim, p[TENTATIVE_MATCH_IOU], matched, free_det)
    m5 = _stage(tentative, free_det, iou, p[LOW_MATCH_IOU], matched, free_det)
    # Step 6: apply the matches.
    rows = np.concatenate((m1[0], m2[0], m3[0], m4[0], m5[0]))
    cols = np.concatenate((m1[1], m2[1], m3[1], m4[1], m5[1]))
    if len(rows):
        _apply(t, rows, cols, boxes, scores, det_col, stamp_ns, p, q)
        if len(m3[0]):
            _relabel(t, m3[0], class_of_col)
    # Step 7: lost, confirmed, dropped.
    t, next_id, confirmed = _settle(t, tentative, matched, stamp_ns, prev_ns, updates, next_id, p)
    # Step 8: new tentative tracks; confirmed on sight with min_hits 1 if they score new_track.
    new = np.nonzero(free_det & (scores >= min(p[PERSIST_SCORE], p[NEW_TRACK])))[0]
    if len(new):
        t = _born(t, boxes[new], scores[new], class_ids[new], det_col[new], stamp_ns, updates, p, q)
        if p[MIN_HITS] <= 1:
            fresh = np.nonzero((t[2] == -1) & (t[10] > 0))[0]
            ids = np.arange(next_id, next_id + len(fresh))
            t[2][fresh], t[3][fresh] = ids, TRACKED
            next_id += len(fresh)
            confirmed = np.concatenate((confirmed, ids))
    # Step 9: what to report.
    t, dropped, rows, box = _report(t, stamp_ns, p)
    report = (t[2][rows], t[13][rows], t[7][rows], box, t[0][rows, 4:6], t[5][rows], t[4][rows], t[3][rows])
    return t, next_id, confirmed, np.concatenate((removed, dropped)), report
