"""The tracker core's settings: one default set, stated in seconds (see byte_tracker.py)."""

from __future__ import annotations

from dataclasses import dataclass

from . import kalman

__all__ = ["TrackerConfig"]


@dataclass(frozen=True)
class TrackerConfig:
    track_high: float = 0.6  # detections >= this take part in stage 1
    track_low: float = 0.1  # detections <= this are ignored entirely
    new_track: float = 0.7  # a tentative track that scored this is confirmed at min_hits
    persistence: bool = False  # the persistence rule below (off: no help on held-out, docs/tracker.md)
    persist_score: float = 0.45  # an unmatched detection >= this starts a tentative track
    persist_s: float = 1.5  # ... confirmed without new_track once seen this long
    persist_ratio: float = 0.8  # ... in at least this share of the updates since its birth
    #                                  ... at a mean score >= persist_score
    persist_gap_s: float = 0.1  # a tentative track missed longer (and > 1 update) is dropped
    clear_score: float = 0.5  # a detection of clear_classes this sure is a clear sighting
    clear_classes: tuple[int, ...] = (0,)  # ... (people: COCO's person, MOT's pedestrian)
    clear_hits: int = 3  # ... this many of them confirm a tentative track; 0 disables
    clear_gap_s: float = 0.5  # ... and one seen clearly is kept through a gap this long
    clear_gate_sigma: float = 1.0  # ... and matched after it with boxes grown this many stds
    match_iou: float = 0.2  # stage 1 min similarity (IoU, x score when fuse_score)
    low_match_iou: float = 0.5  # stage 2 (low-score detections) min IoU
    tentative_match_iou: float = 0.3  # stage 3 (unconfirmed tracks) min similarity
    relabel_iou: float = 0.8  # cross-class match for label flicker; > 1 disables
    duplicate_iou: float = 0.85  # a lost and a tracked track this close: one goes; > 1 keeps both
    fuse_score: bool = True  # high-stage similarity = IoU * detection score
    gate_sigma: float = 0.0  # new tracks' IoU grows boxes by this many position stds; 0: plain
    #                          (1.0 in 9fc6f89: no help on held-out, docs/tracker.md)
    low_rescues_lost: bool = True  # low-score boxes also revive lost tracks that never scored high
    min_hits: int = 2  # hits before a track is confirmed
    lost_buffer_s: float = 1.0  # a lost track is kept this long (ByteTrack: 30 f @ 30 fps;
    #                             1.5 in 3058a72, back to 7e9ee9e's: docs/tracker.md)
    coast_s: float = 0.2  # an occluded confirmed track is reported this long
    coast_ioa: float = 0.5  # ... if a tracked box covers this much of it; 0: any miss
    ego_motion_min: int = 0  # matches needed to estimate the image shift; 0 disables (3 before
    #                          #28: no help on held-out with these noise settings, docs/tracker.md)
    pan_shift: float = 0.1  # an image shift past this share of a box is a pan
    output_box: str = "filtered"  # "filtered" (Kalman posterior) or "detection"
    meas_std: float = kalman.NoiseModel.meas_std
    accel_std: float = 1.03  # 7e9ee9e's (0.5 in 3058a72: worse on held-out, docs/tracker.md)
    pos_walk_std: float = kalman.NoiseModel.pos_walk_std
    init_pos_std: float = kalman.NoiseModel.init_pos_std
    init_vel_std: float = kalman.NoiseModel.init_vel_std

    def __post_init__(self) -> None:
        object.__setattr__(self, "clear_classes", tuple(int(k) for k in self.clear_classes))  # a list from JSON
        if not 0.0 <= self.track_low <= self.track_high <= 1.0:
            raise ValueError("need 0 <= track_low <= track_high <= 1")
        if self.min_hits < 1 or self.lost_buffer_s < 0 or self.persist_s < 0:
            raise ValueError("min_hits >= 1, lost_buffer_s >= 0, persist_s >= 0 required")
        if self.clear_hits < 0 or self.clear_gap_s < 0:
            raise ValueError("clear_hits >= 0 and clear_gap_s >= 0 required")
        if not 0.0 < self.persist_ratio <= 1.0:
            raise ValueError("need 0 < persist_ratio <= 1")
        if self.output_box not in ("filtered", "detection"):
            raise ValueError("output_box must be 'filtered' or 'detection'")

    @property
    def noise(self) -> kalman.NoiseModel:
        return kalman.NoiseModel(self.meas_std, self.accel_std, self.pos_walk_std, self.init_pos_std, self.init_vel_std)
