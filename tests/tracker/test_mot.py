"""MOTChallenge I/O, TrackEval scoring and the track-mot command (synthetic + real data)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from services.mot import track_mot as mot
from shared.settings import new_parser

REPO = Path(__file__).resolve().parents[2]


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_read_detections_groups_frames_as_xyxy(tmp_path):
    p = write(
        tmp_path / "det.txt",
        "2,-1,10,20,30,40,0.5,-1,-1,-1\n1,-1,0,0,10,10,0.9,-1,-1,-1\n2,-1,5,5,5,5,0.25,-1,-1,-1\n\n",
    )
    dets = mot.read_detections(p)
    assert sorted(dets) == [1, 2]
    np.testing.assert_allclose(dets[2].boxes, [[10, 20, 40, 60], [5, 5, 10, 10]])
    np.testing.assert_allclose(dets[2].scores, [0.5, 0.25])
    assert dets[1].class_ids.tolist() == [0]
    assert mot.read_detections(write(tmp_path / "empty.txt", "")) == {}


def test_seqinfo_and_gt_formats(tmp_path):
    (tmp_path / "det").mkdir()
    write(tmp_path / "seqinfo.ini", "[Sequence]\nname=S\nframeRate=14\nseqLength=9\nimWidth=640\nimHeight=480\n")
    assert mot.find_seqinfo(tmp_path / "det" / "det.txt") == tmp_path / "seqinfo.ini"
    assert mot.read_seqinfo(tmp_path / "seqinfo.ini") == mot.SeqInfo("S", 14.0, 9, 640, 480)
    gt17 = mot.read_gt(write(tmp_path / "g17.txt", "1,1,0,0,10,10,1,1,1\n1,2,5,5,5,5,0,7,0.5\n"))
    assert not gt17.mot15 and gt17.rows[:, 7].tolist() == [1, 7]
    gt15 = mot.read_gt(write(tmp_path / "g15.txt", "1,1,0,0,10,10,1,-1,-1,-1\n"))
    assert gt15.mot15 and gt15.rows[:, 7].tolist() == [1]
    assert list(mot.half_val_frames(600)) == list(range(302, 601))


def test_mot15_ground_truth_with_world_coordinates(tmp_path):
    # TUD-Stadtmitte style: world x, y, z in columns 8-10 (column 8 is no class)
    text = "1,1,10,20,30,60,1,1.5,7.25,0\n1,2,50,20,30,60,1,12,3,0\n2,1,11,20,30,60,0,1.6,7.2,0\n"
    gt = mot.read_gt(write(tmp_path / "gt.txt", text))
    assert gt.mot15 and gt.rows[:, 7].tolist() == [1, 1, 1] and len(gt.rows) == 3
    perfect = np.array([[1, 4, 10, 20, 30, 60], [1, 5, 50, 20, 30, 60]], float)
    pytest.importorskip("trackeval")
    m = mot.evaluate(gt, perfect, [1, 2]).metrics
    assert (m.MOTA, m.TP, m.FN, m.FP, m.gt_ids) == (1.0, 2, 0, 0, 2)  # flag 0 row not scored
    # --gt-format overrides what the column count says
    assert not mot.read_gt(write(tmp_path / "g.txt", "1,1,0,0,9,9,1,1,1,1\n"), "mot16").mot15
    assert mot.read_gt(write(tmp_path / "g9.txt", "1,1,0,0,9,9,1,7,1\n"), "mot15").mot15
    with pytest.raises(mot.MotError, match="class column"):
        mot.read_gt(write(tmp_path / "g7.txt", "1,1,0,0,9,9,1\n"), "mot16")
    with pytest.raises(mot.MotError, match="gt format"):
        mot.read_gt(tmp_path / "g7.txt", "mot42")


def test_true_frame_rates(shared_data, tmp_path):
    assert mot.sequence_fps(shared_data / "mot" / "TUD-Campus" / "det.txt") == 25.0
    assert mot.sequence_fps(shared_data / "mot" / "MOT17-05" / "det.txt") == 14.0  # seqinfo.ini
    assert mot.sequence_fps(write(tmp_path / "det.txt", ""), 12.5) == 12.5


def _trackeval_reference(tmp: Path, seq: str, gt_text: str, rows, n: int, benchmark: str):
    """TrackEval's own evaluator (public API) on a MOTChallenge directory layout."""
    trackeval = pytest.importorskip("trackeval")
    (tmp / "gt" / seq / "gt").mkdir(parents=True)
    (tmp / "gt" / seq / "gt" / "gt.txt").write_text(gt_text)
    (tmp / "gt" / seq / "seqinfo.ini").write_text(f"[Sequence]\nname={seq}\nseqLength={n}\n")
    (tmp / "seqmap.txt").write_text(f"name\n{seq}\n")
    (tmp / "trk" / "ours" / "data").mkdir(parents=True)
    mot.write_results(tmp / "trk" / "ours" / "data" / f"{seq}.txt", rows)
    quiet = {"PRINT_CONFIG": False}
    evaluator = trackeval.Evaluator(
        {
            "USE_PARALLEL": False,
            "PRINT_RESULTS": False,
            "PRINT_CONFIG": False,
            "OUTPUT_SUMMARY": False,
            "OUTPUT_DETAILED": False,
            "PLOT_CURVES": False,
            "TIME_PROGRESS": False,
            "DISPLAY_LESS_PROGRESS": True,
            "LOG_ON_ERROR": None,
        }
    )
    dataset = trackeval.datasets.MotChallenge2DBox(
        {
            "GT_FOLDER": str(tmp / "gt"),
            "TRACKERS_FOLDER": str(tmp / "trk"),
            "TRACKERS_TO_EVAL": ["ours"],
            "BENCHMARK": benchmark,
            "SKIP_SPLIT_FOL": True,
            "SEQMAP_FILE": str(tmp / "seqmap.txt"),
            "OUTPUT_FOLDER": str(tmp / "out"),
            **quiet,
        }
    )
    metrics = [trackeval.metrics.HOTA(quiet), trackeval.metrics.CLEAR(quiet), trackeval.metrics.Identity(quiet)]
    res, _ = evaluator.evaluate([dataset], metrics)
    r = res["MotChallenge2DBox"]["ours"][seq]["pedestrian"]
    written = np.loadtxt(tmp / "trk" / "ours" / "data" / f"{seq}.txt", delimiter=",")[:, :6]
    return r, written


@pytest.mark.parametrize("seq, world", [("MOT17-05", False), ("TUD-Campus", True)])
def test_scores_equal_trackevals_own_evaluator(shared_data, tmp_path, capsys, seq, world):
    src = shared_data / "mot" / seq
    gt_text = (src / "gt.txt").read_text()
    if world:  # give the MOT15 file world coordinates, as TUD-Stadtmitte has
        rng = np.random.default_rng(0)
        gt_text = "".join(
            ",".join(ln.split(",")[:7] + [f"{v:.3f}" for v in rng.uniform(0, 20, 3)]) + "\n"
            for ln in gt_text.splitlines()
            if ln.strip()
        )
    gt = mot.read_gt(write(tmp_path / "gt.txt", gt_text))
    n = int(gt.rows[:, 0].max())
    run = mot.track_sequence(mot.read_detections(src / "det.txt"), mot.sequence_fps(src / "det.txt"), range(1, n + 1))
    ref, written = _trackeval_reference(tmp_path, seq, gt_text, run.rows, n, "MOT15" if world else "MOT17")
    capsys.readouterr()
    m = mot.evaluate(gt, written, range(1, n + 1)).metrics
    assert m.HOTA == pytest.approx(float(np.mean(ref["HOTA"]["HOTA"])), abs=1e-12)
    assert m.MOTA == pytest.approx(float(ref["CLEAR"]["MOTA"]), abs=1e-12)
    assert m.IDF1 == pytest.approx(float(ref["Identity"]["IDF1"]), abs=1e-12)
    assert (m.IDSW, m.FP, m.FN) == (ref["CLEAR"]["IDSW"], ref["CLEAR"]["CLR_FP"], ref["CLEAR"]["CLR_FN"])
    assert m.MOTA > 0.5


def test_stride_keeps_true_stamps_and_scores_kept_frames(tmp_path):
    det = write(tmp_path / "det.txt", "".join(f"{f},-1,{10 + 3 * f},10,40,80,0.9,-1,-1,-1\n" for f in range(1, 61)))
    gt = write(tmp_path / "gt.txt", "".join(f"{f},1,{10 + 3 * f},10,40,80,1,-1,-1,-1\n" for f in range(1, 61)))
    r = _cli(det, "--gt", gt, "--fps", 20, "--stride", 3, "--out", tmp_path / "res.txt")
    assert r.returncode == 0, r.stderr
    assert "20 fps / 3" in r.stdout and "20 frames" in r.stdout
    rows = np.loadtxt(tmp_path / "res.txt", delimiter=",")
    assert set(rows[:, 0].astype(int).tolist()) <= set(range(1, 61, 3))
    assert _cli(det, "--stride", 0).returncode == 2


def test_write_results_round_trip(tmp_path):
    rows = np.array([[1, 3, 10.123, 20, 30, 40], [2, 3, 11, 21, 30, 40]])
    mot.write_results(tmp_path / "r.txt", rows)
    lines = (tmp_path / "r.txt").read_text().splitlines()
    assert lines[0] == "1,3,10.12,20.00,30.00,40.00,1,-1,-1,-1"
    back = np.loadtxt(tmp_path / "r.txt", delimiter=",")[:, :6]
    np.testing.assert_allclose(back, rows, atol=0.01)


def _gt(rows):
    return mot.GroundTruth(np.array(rows, float), mot15=False)


def test_evaluate_perfect_and_distractor_rules():
    pytest.importorskip("trackeval")
    gt = _gt(
        [[f, 1, 10 + f, 10, 20, 40, 1, 1] for f in range(1, 11)]
        + [[f, 2, 200, 10, 20, 40, 1, 7] for f in range(1, 11)]  # static person: distractor
        + [[f, 3, 400, 10, 20, 40, 0, 1] for f in range(1, 11)]
    )  # consider-flag 0
    perfect = np.array([[f, 5, 10 + f, 10, 20, 40] for f in range(1, 11)], float)
    m = mot.evaluate(gt, perfect, range(1, 11)).metrics
    assert (m.MOTA, m.IDF1, m.IDSW, m.FP, m.FN) == (1.0, 1.0, 0, 0, 0)
    assert m.HOTA == pytest.approx(1.0) and m.gt_ids == 1
    # boxes on the distractor are dropped, not counted as false positives
    extra = np.array([[f, 6, 200, 10, 20, 40] for f in range(1, 11)], float)
    m = mot.evaluate(gt, np.concatenate([perfect, extra]), range(1, 11)).metrics
    assert (m.MOTA, m.FP) == (1.0, 0)
    # an id switch halfway and a missed frame
    switched = perfect.copy()
    switched[5:, 1] = 9
    m = mot.evaluate(gt, switched[switched[:, 0] != 3], range(1, 11)).metrics
    assert (m.IDSW, m.FN, m.FP) == (1, 1, 0) and m.IDF1 < 1.0
    # frames outside the scored range are ignored on both sides
    m = mot.evaluate(gt, perfect, range(6, 11)).metrics
    assert (m.TP, m.FN) == (5, 0)
    both = mot.combine([mot.evaluate(gt, perfect, range(1, 6)), mot.evaluate(gt, switched, range(6, 11))])
    assert both.metrics.TP == 10 and both.metrics.MOTA == 1.0


def test_track_sequence_stamps_and_half_val_frames():
    dets = {
        f: mot.FrameDetections(np.array([[10.0 + 2 * f, 10, 50 + 2 * f, 90]]), np.array([0.9]), np.zeros(1, np.int64))
        for f in range(1, 21)
    }
    run = mot.track_sequence(dets, 10.0, mot.half_val_frames(20))
    assert run.updates == 9 and run.rows[:, 0].min() >= 12  # tracker never saw frame < 12
    assert set(run.rows[:, 1].tolist()) == {1} and run.fps > 0


def _cli(*argv):
    return subprocess.run(
        [sys.executable, "-m", "services", "track-mot", *map(str, argv)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_cli_errors_are_one_line_exit_2(tmp_path):
    bad = write(tmp_path / "bad.txt", "1,2,three\n")
    cases = [
        (tmp_path / "missing.txt",),
        (bad,),
        (write(tmp_path / "short.txt", "1,2,3\n"),),
        ("--gt-format", "mot99", bad),
        (bad, bad, "--gt", bad),
        ("--fps", "-1", bad),
        ("--track-high", "2", bad),
        (bad, bad, "--out", tmp_path / "one.txt"),
        ("--no-such-flag", bad),
    ]
    for argv in cases:
        r = _cli(*argv)
        assert r.returncode == 2, (argv, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("visionmesh track-mot: error: "), r.stderr
        assert "Traceback" not in r.stderr


def test_cli_writes_results(tmp_path):
    det = write(tmp_path / "det.txt", "".join(f"{f},-1,{10 + 2 * f},10,40,80,0.9,-1,-1,-1\n" for f in range(1, 31)))
    r = _cli(det, "--out", tmp_path / "res.txt", "--fps", 25)
    assert r.returncode == 0, r.stderr
    assert "frames/s" in r.stdout
    rows = np.loadtxt(tmp_path / "res.txt", delimiter=",")
    assert rows.shape[1] == 10 and set(rows[:, 1]) == {1} and rows[0, 0] == 2
    r = _cli(det, det, "--out", tmp_path / "outdir")
    assert r.returncode == 0 and (tmp_path / "outdir" / f"{tmp_path.name}.txt").is_file()


@pytest.mark.parametrize(
    "seq, half, floors",
    [
        ("TUD-Campus", False, {"MOTA": 0.5, "IDF1": 0.6, "HOTA": 0.45}),  # measured .66/.78/.56
        ("MOT17-05", True, {"MOTA": 0.65, "IDF1": 0.7, "HOTA": 0.55}),  # measured .77/.81/.63
    ],
)
def test_real_sequences_meet_floors(shared_data, tmp_path, capsys, seq, half, floors):
    pytest.importorskip("trackeval")
    det = shared_data / "mot" / seq / "det.txt"
    args = [str(det), "--score", "--out", str(tmp_path)] + (["--half-val"] if half else [])
    parser = new_parser("visionmesh track-mot", "")
    mot.add_arguments(parser)
    assert mot.run(parser.parse_args(args)) == 0
    printed = capsys.readouterr().out
    assert seq in printed and "HOTA" in printed
    rows = np.loadtxt(tmp_path / f"{seq}.txt", delimiter=",")
    info = mot.find_seqinfo(det)
    n = mot.read_seqinfo(info).seq_length if info else 71
    frames = mot.half_val_frames(n) if half else range(1, n + 1)
    assert rows[:, 0].min() >= frames[0]
    m = mot.evaluate(mot.read_gt(det.parent / "gt.txt"), rows, frames).metrics
    for name, floor in floors.items():
        assert getattr(m, name) > floor, (name, getattr(m, name))
    assert m.IDSW < 0.05 * m.TP
