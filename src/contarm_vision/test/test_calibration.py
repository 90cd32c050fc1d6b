"""Calibration as a lab meets it: boards turned about their normal, symmetric boards, bad sets,
JPEG files, LED counts, and capture from two devices (image sequences standing in for webcams)."""
import cv2
import numpy as np
import pytest
from contarm_vision.calibrate import calibrate_stereo_report, half_turn_symmetric
from contarm_vision.camera import StereoCalibration
from contarm_vision.render import render_checkerboard, render_leds
from contarm_vision.rig import CALIBRATION_LEDS, LOOK_AT, default_rig
from contarm_vision.vision_cli import calibrate_main, capture_pairs
from scipy.spatial.transform import Rotation

RIG = default_rig()

pytestmark = pytest.mark.untimed   # calibrations from rendered images: at nice 19 beside the clock-paced tests


def spun_poses(n, squares, seed=3):
    """Board poses in view of both cameras, every third turned 80-100 degrees about its normal (where
    findChessboardCorners numbers a half-turn-symmetric board differently in the two images), the
    others at any angle."""
    rng = np.random.default_rng(seed)
    facing = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]).T
    for k in range(n):
        spin = np.radians(80 + 20 * rng.random()) if k % 3 == 0 else rng.uniform(-np.pi, np.pi)
        R = facing @ Rotation.from_euler("xyz", [rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), spin]).as_matrix()
        centre = np.array([squares[0] * 0.025 / 2, squares[1] * 0.025 / 2, 0.0])
        yield R, LOOK_AT + np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.15, 0.05),
                                     rng.uniform(-0.05, 0.05)]) - R @ centre


def board_pairs(squares, n=24, seed=7):
    rng = np.random.default_rng(seed)
    return [(f"{k:03d}", render_checkerboard(RIG.left, R, t, squares=squares, rng=rng),
             render_checkerboard(RIG.right, R, t, squares=squares, rng=rng))
            for k, (R, t) in enumerate(spun_poses(n, squares))]


def test_the_default_board_is_not_symmetric_under_a_half_turn():
    assert not half_turn_symmetric((10, 7)) and half_turn_symmetric((9, 7)) and half_turn_symmetric((8, 6))
    report = calibrate_stereo_report(board_pairs((10, 7)), squares=(10, 7))
    assert len(report.used) == 24 and not report.dropped
    assert abs(report.calibration.right.K[0, 0] - 600.0) < 3.0 and report.rms_stereo < 0.5


def test_pairs_numbered_from_opposite_ends_are_dropped():
    pairs = board_pairs((9, 7))
    report = calibrate_stereo_report(pairs, squares=(9, 7))
    flipped = [name for name, reason in report.dropped if "opposite ends" in reason]
    assert flipped and len(report.used) + len(report.dropped) == 24
    # kept: the rig is recovered (the true right focal length is 600 px)
    assert abs(report.calibration.right.K[0, 0] - 600.0) < 3.0 and report.rms_stereo < 0.5
    # without the check the same set ruins the stereo solution (as the issue saw: RMS 23.5 px)
    ruined = calibrate_stereo_report(pairs, squares=(9, 7), max_pair_angle_deg=360.0)
    assert ruined.rms_stereo > 5.0


def write_pairs(directory, pairs, ext=".png"):
    directory.mkdir(parents=True, exist_ok=True)
    for name, left, right in pairs:
        cv2.imwrite(str(directory / f"left_{name}{ext}"), left)
        cv2.imwrite(str(directory / f"right_{name}{ext}"), right)


def test_calibrate_stereo_reports_pairs_and_rms_and_reads_jpeg(tmp_path, capsys):
    pairs = board_pairs((10, 7), n=12)
    blank = np.full_like(pairs[0][1], 90)
    write_pairs(tmp_path / "boards", pairs + [("099", blank, pairs[0][2])], ext=".jpg")
    out = tmp_path / "stereo.yaml"
    assert calibrate_main(["stereo", "--images", str(tmp_path / "boards"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "dropped pair 099: board (10x7 squares) not found in the left image" in text
    assert "12 pairs used, 1 dropped; RMS left" in text and "stereo" in text
    assert StereoCalibration.from_yaml(out).rms < 1.0


def test_calibrate_stereo_exits_non_zero_above_the_gate(tmp_path, capsys):
    write_pairs(tmp_path / "boards", board_pairs((10, 7), n=8))
    out = tmp_path / "stereo.yaml"
    assert calibrate_main(["stereo", "--images", str(tmp_path / "boards"), "--out", str(out),
                           "--max-rms", "0.01"]) == 3
    err = capsys.readouterr().err
    assert "RMS" in err and "above --max-rms 0.01 px" in err and not out.exists()
    # the wrong board size given: not found anywhere, a clear error
    assert calibrate_main(["stereo", "--images", str(tmp_path / "boards"), "--out", str(out),
                           "--squares", "7", "5"]) == 2


def test_calibrate_base_refuses_a_count_that_does_not_match_the_layout(tmp_path, capsys):
    stereo = tmp_path / "stereo.yaml"
    RIG.to_yaml(stereo)
    rng = np.random.default_rng(0)
    leds = [(f"{k:03d}", render_leds(RIG.left, q[None], rng=rng), render_leds(RIG.right, q[None], rng=rng))
            for k, q in enumerate(np.vstack([CALIBRATION_LEDS, CALIBRATION_LEDS[:1]]))]
    write_pairs(tmp_path / "leds", leds)
    assert calibrate_main(["base", "--calibration", str(stereo), "--images", str(tmp_path / "leds"),
                           "--out", str(tmp_path / "out.yaml")]) == 2
    err = capsys.readouterr().err
    assert "8 image pairs" in err and "the layout has 7 LEDs" in err, err
    write_pairs(tmp_path / "seven", leds[:7])
    assert calibrate_main(["base", "--calibration", str(stereo), "--images", str(tmp_path / "seven"),
                           "--out", str(tmp_path / "out.yaml")]) == 0


def test_capture_saves_synchronised_pairs_with_the_board_in_both(tmp_path):
    """Two capture devices as OpenCV opens them: here image sequences (cv2.VideoCapture reads
    'left_%03d.png' like a camera), 6 frames, the board hidden in one of the right frames."""
    pairs = board_pairs((10, 7), n=6)
    source = tmp_path / "devices"
    pairs[2] = (pairs[2][0], pairs[2][1], np.full_like(pairs[2][2], 90))
    write_pairs(source, pairs)
    lines = []
    saved = capture_pairs([str(source / "left_%03d.png"), str(source / "right_%03d.png")], tmp_path / "out", 6, 0.0,
                          (10, 7), log=lines.append)
    assert saved == 5 and len(lines) == 6 and "pair 3/6: board in left yes, right no; 2 saved" in lines[2]
    assert sorted(p.name for p in (tmp_path / "out").glob("left_*.png")) == [f"left_{k:03d}.png" for k in range(5)]
    assert np.array_equal(cv2.imread(str(tmp_path / "out" / "right_002.png"), cv2.IMREAD_GRAYSCALE), pairs[3][2])
    with pytest.raises(Exception, match="cannot open the left capture device"):
        capture_pairs(["/dev/no-such-camera", "1"], tmp_path / "x", 1, 0.0, (10, 7))
