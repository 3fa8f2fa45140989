"""``visionmesh track SOURCE...``: detect and track in one process, in the habits of ``yolo track``.

The same model, tracker and events as the pipeline, with no Zenoh: each source's frames are
stamped as the camera stamps them in lossless flow (frames.py), detected by the detector's own
parts (detect.py) and tracked by the tracker's (tracking.py), one camera per source (cam0,
cam1... as ``up`` names them). So its unique counts are those of ``visionmesh up --flow
lossless --no-loop`` on the same sources.

On stderr, a line per frame as Ultralytics prints it (``video 1/1 (frame 12/1394) a.mp4:
768x432 2 persons, 14.1ms``, the tracks matched in that frame, the inference time), then
``Speed: ... ms track per image at shape (1, 3, H, W)``. On stdout, each source's unique counts
per label (``unique: person=6``). ``--json-out`` writes a JSON Lines record per frame (its
tracks and the events it caused) and one per source at its end; ``--save`` an annotated mp4
per source, ``--save-txt`` MOTChallenge rows (``frame,id,x,y,w,h,score,-1,-1,-1``, frames from
1), both into ``runs/track/track`` (then ``track2``...) or ``--save-dir``. Bad flags or sources:
one ``visionmesh track: error: ...`` line and exit status 2.
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.detector.detect_output import progress_line, speed_line
from services.detector.model import Detector
from services.sources.base import Source
from services.track.detect import LocalDetector
from services.track.frames import CameraFrames
from services.track.outputs import TrackFiles
from services.track.records import end_record, frame_record, labelled, mot_rows, unique_text
from services.track.tracking import LocalTracker
from shared import messages as m
from shared.settings import UsageError

PROG = "visionmesh track"
HELP = "detect and track sources in one process (like yolo track), the pipeline's model and tracker"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "sources",
        nargs="+",
        metavar="SOURCE",
        help="video files, image folders, recordings, webcams (0), streams (rtsp://) or 'demo'",
    )
    parser.add_argument("--model", type=Path, metavar="PATH", help="ONNX detector (default: YOLOX-Nano)")
    parser.add_argument("--assets", metavar="DIR", help="assets folder (models/, videos/) instead of the cache")
    parser.add_argument("--save", action="store_true", help="write an annotated mp4 per source (ids, boxes)")
    parser.add_argument("--show-trails", action="store_true", help="--save: draw each object's recent path")
    parser.add_argument(
        "--save-txt", action="store_true", help="write MOTChallenge rows per source into <save dir>/mot/<stem>.txt"
    )
    parser.add_argument(
        "--save-dir",
        type=Path,
        metavar="DIR",
        help="where --save and --save-txt write (default: runs/track/track, then track2...)",
    )
    parser.add_argument("--json-out", type=Path, metavar="FILE", help="write JSON Lines: one record per frame")
    parser.add_argument("--threads", type=int, default=0, metavar="N", help="onnxruntime threads (0: its default)")
    parser.add_argument("--quiet", action="store_true", help="no line per frame on stderr")


def _open_sources(specs: list[str], assets_dir: str | None) -> list[tuple[str, Source]]:
    """Every source opened before any work, so a bad one fails first (UsageError)."""
    from services.sources.source import open_source
    from shared import assets

    opened: list[tuple[str, Source]] = []
    try:
        for spec in specs:
            opened.append((spec, open_source(assets.resolve_source(spec, assets_dir))))
    except UsageError:
        for _spec, source in opened:
            source.close()
        raise
    return opened


def _load(args: argparse.Namespace) -> Detector:
    """The detector's model as the service opens it (services/detector/service.py)."""
    from services.detector.model import ModelError, load_model
    from shared import assets

    if args.threads < 0:
        raise UsageError(f"invalid --threads {args.threads}: must be >= 0")
    path = args.model or assets.resolve("yolox_nano", args.assets)
    try:
        detector = load_model(path, threads=args.threads or None)
    except (ModelError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    detector.warmup(2)
    return detector


@dataclass(frozen=True)
class Where:
    """Which source a frame is of, for its line on stderr."""

    kind: str
    index: int
    total: int
    spec: str
    frames: int | None


class Run:
    """One run over every source: the parts, the files and the stage totals."""

    def __init__(self, args: argparse.Namespace, detector: Detector, files: TrackFiles):
        self.args = args
        self.detector = LocalDetector(detector)
        self.tracker = LocalTracker()
        self.files = files
        self.totals = {"preprocess": 0.0, "inference": 0.0, "track": 0.0}
        self.count = 0
        self.unique: list[tuple[str, str, dict[str, int]]] = []
        self.interrupted = False

    def source(self, index: int, total: int, spec: str, source: Source, camera_id: str) -> None:
        """Every frame of ``source`` as camera ``camera_id``, then its end of stream. Ctrl-C ends
        the source there, as its end would (its tracks end, its counts are reported)."""
        frames = CameraFrames(source, camera_id)
        self.files.start(Path(spec).name or spec, source.info.fps)
        where = Where("image" if source.info.kind == "folder" else "video", index, total, spec, source.info.frame_count)
        try:
            for img, frame in frames:
                self._frame(where, img, frame)
        except KeyboardInterrupt:
            self.interrupted = True
        if frames.counts.error:
            print(f"{PROG}: {spec}: stopped early: {frames.counts.error}", file=sys.stderr, flush=True)
        ended = self.tracker.end_of_stream(frames.end_of_stream(socket.gethostname(), os.getpid()))
        unique = self.tracker.unique(camera_id)
        self.files.record(end_record(spec, camera_id, frames.seq, ended, unique))
        self.files.end_source()
        self.unique.append((spec, camera_id, unique))

    def _frame(self, where: Where, img: np.ndarray, frame: m.Frame) -> None:
        detections = self.detector.detect(frame)
        tracks, events = self.tracker.apply(detections)
        if not tracks:  # lossless and in order: each frame's Tracks come out at once
            raise RuntimeError(f"the tracker published no Tracks for frame {frame.seq}")
        msg = tracks[-1]
        # "track": everything after the model, as Ultralytics' postprocess covers its tracker
        track_ms = detections.postprocess_ms + sum(t.tracking_ms for t in tracks)
        self._count(detections.preprocess_ms, detections.inference_ms, track_ms)
        number = frame.seq + 1
        self.files.frame(img, msg.tracks, mot_rows(number, msg.tracks))
        self.files.record(frame_record(where.spec, number, msg, events, frame.width, frame.height))
        if not self.args.quiet:
            line = progress_line(
                where.kind, where.index, where.total, where.spec, frame.width, frame.height,
                labelled(msg.tracks), detections.inference_ms, number, where.frames or 0,
            )  # fmt: skip
            print(line, file=sys.stderr, flush=True)

    def _count(self, preprocess_ms: float, inference_ms: float, track_ms: float) -> None:
        self.totals["preprocess"] += preprocess_ms
        self.totals["inference"] += inference_ms
        self.totals["track"] += track_ms
        self.count += 1

    def report(self) -> None:
        if not self.args.quiet and self.count:
            w, h = self.detector.detector.input_size
            print(speed_line(self.totals, self.count, (1, 3, h, w), last="track"), file=sys.stderr, flush=True)
        if self.files.save_dir is not None and not self.args.quiet:
            print(f"Results saved to {self.files.save_dir}", file=sys.stderr, flush=True)
        for spec, camera_id, unique in self.unique:
            where = "" if len(self.unique) == 1 else f" {camera_id} ({spec})"
            print(f"unique{where}: {unique_text(unique)}", flush=True)


def run(args: argparse.Namespace) -> int:
    """``visionmesh track`` with its parsed flags; UsageError for a bad flag or source."""
    sources = _open_sources(args.sources, args.assets)
    try:
        files = TrackFiles(args.save, args.save_txt, args.show_trails, args.json_out, args.save_dir)
        work = Run(args, _load(args), files)
        try:
            for index, (spec, source) in enumerate(sources, 1):
                camera_id = "cam0" if len(sources) == 1 else f"cam{index - 1}"
                work.source(index, len(sources), spec, source, camera_id)
                if work.interrupted:
                    break
        finally:
            files.close()
        work.report()
        if work.interrupted:
            return 130
    finally:
        for _spec, source in sources:
            source.close()
    return 0
