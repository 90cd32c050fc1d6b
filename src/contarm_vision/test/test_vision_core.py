"""Vision pipeline on rendered images: centroids, calibration, registration, triangulation."""
import numpy as np
import pytest

from contarm_vision.calibrate import calibrate_stereo, register_base, rigid_transform
from contarm_vision.camera import CalibrationError, Camera, StereoCalibration
from contarm_vision.detect import DetectionError, LedDetector
from contarm_vision.render import render_checkerboard, render_leds
from contarm_vision.rig import CALIBRATION_LEDS, board_poses, default_rig
from contarm_vision.stereo import FramePairer, TriangulationError, triangulate

RIG = default_rig()


def workspace_points(n, seed):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-0.2, 0.2, n), rng.uniform(-0.2, 0.2, n), rng.uniform(0.5, 0.6, n)])


def test_centroid_is_subpixel_on_rendered_blobs():
    rng = np.random.default_rng(3)
    errors = []
    for p in workspace_points(40, 1):
        image = render_leds(RIG.left, p[None], rng=rng)
        found = LedDetector(roi=0).detect(image)
        errors.append(np.hypot(*(np.array([found.u, found.v]) - RIG.left.project(p[None])[0])))
    assert np.sqrt(np.mean(np.square(errors))) < 0.05 and max(errors) < 0.15  # [px]


def test_rendered_frames_have_the_stated_noise_and_light_and_are_reproducible():
    """The frame's statistics from their closed forms, not from the renderer: the dark frame is the
    background plus Gaussian read noise, rounded (variance sigma^2 + 1/12, the quantisation's); an LED's
    light falls off as the Gaussian of the blur and its disc, its peak at the projected point; one seed,
    one frame."""
    p = np.array([[0.02, -0.01, 0.57]])
    frame = render_leds(RIG.left, p, background=40.0, noise_std=3.0, rng=np.random.default_rng(7))
    assert frame.dtype == np.uint8 and frame.shape == (RIG.left.size[1], RIG.left.size[0])
    u, v = RIG.left.project(p)[0]
    rows, cols = np.mgrid[0:frame.shape[0], 0:frame.shape[1]]
    dark = np.hypot(cols - u, rows - v) > 40
    assert abs(frame[dark].mean() - 40.0) < 0.05
    assert abs(frame[dark].std() - np.sqrt(9.0 + 1 / 12)) < 0.05
    # the light: peak - background at the centre, e^-1/2 of it at one sigma (sigma = hypot(blur, r / 2))
    radius = RIG.left.K[0, 0] * 0.0025 / RIG.left.depth(p)[0]
    sigma = np.hypot(1.2, 0.5 * radius)
    near = np.abs(np.hypot(cols - u, rows - v) - sigma) < 0.5
    centre = np.hypot(cols - u, rows - v) < 0.5
    clean = render_leds(RIG.left, p, background=40.0, noise_std=0.0)
    assert np.all(np.abs(clean[centre].astype(float) - 40.0 - 190.0 * np.exp(-np.hypot(
        cols[centre] - u, rows[centre] - v) ** 2 / (2 * sigma ** 2))) <= 0.5)
    assert abs(clean[near].mean() - 40.0 - 190.0 * np.exp(-0.5)) < 6.0
    again = render_leds(RIG.left, p, background=40.0, noise_std=3.0, rng=np.random.default_rng(7))
    other = render_leds(RIG.left, p, background=40.0, noise_std=3.0, rng=np.random.default_rng(8))
    assert np.array_equal(frame, again) and not np.array_equal(frame, other)


def test_no_led_and_two_leds_are_reported_not_guessed():
    dark = render_leds(RIG.left, np.zeros((0, 3)))
    with pytest.raises(DetectionError, match="no LED"):
        LedDetector().detect(dark)
    two = render_leds(RIG.left, np.array([[0.0, 0.0, 0.57], [0.1, 0.0, 0.57]]))
    with pytest.raises(DetectionError, match="2 plausible"):
        LedDetector().detect(two)
    with pytest.raises(DetectionError, match="mono8"):
        LedDetector().detect(np.zeros((4, 4), np.float32))


def test_the_whole_frame_blob_count_searched_where_one_can_be_equals_the_whole_frames():
    """`_count_blobs` (the check for a second LED) blurs and labels only a window around the raw
    pixels above the threshold. Against the plain whole-frame blur, threshold and connected
    components (OpenCV's default kernel for the sigma): the same count on 400 random frames of 0-4
    blobs of random size and brightness, at random places, frame edges and corners included, one in
    three of them just at the threshold, over noise; and the explicit kernel is OpenCV's default."""
    import cv2

    rng = np.random.default_rng(7)
    for sigma in (0.0, 0.6, 1.0, 1.7, 2.5):
        detector = LedDetector(blur_px=sigma, threshold=100, min_area=3, max_area=400)
        if sigma:
            frame = rng.integers(0, 256, (60, 80), dtype=np.uint8)
            r = detector._blur_radius
            assert np.array_equal(cv2.GaussianBlur(frame, (0, 0), sigma),
                                  cv2.GaussianBlur(frame, (2 * r + 1, 2 * r + 1), sigma))
        for _ in range(80):
            h, w = 120, 160
            frame = np.clip(rng.normal(30, 8, (h, w)), 0, 255).astype(np.uint8)
            for _ in range(rng.integers(0, 5)):
                cy, cx = rng.integers(-2, h + 2), rng.integers(-2, w + 2)
                size = rng.uniform(0.7, 4.0)
                peak = rng.uniform(95, 110) if rng.random() < 1 / 3 else rng.uniform(110, 255)
                yy, xx = np.mgrid[0:h, 0:w]
                blob = peak * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * size ** 2))
                frame = np.maximum(frame, np.clip(blob, 0, 255).astype(np.uint8))
            smooth = cv2.GaussianBlur(frame, (0, 0), sigma) if sigma else frame
            count, _, stats, _ = cv2.connectedComponentsWithStats(
                cv2.threshold(smooth, 100, 255, cv2.THRESH_BINARY)[1], connectivity=8)
            expected = sum(3 <= stats[k, cv2.CC_STAT_AREA] <= 400 for k in range(1, count))
            assert detector._count_blobs(frame) == expected, (sigma, expected)


def test_roi_follows_the_led_and_falls_back_to_the_whole_frame():
    detector = LedDetector(roi=40)
    for p in ([0.0, 0.0, 0.57], [0.005, 0.0, 0.57], [0.15, 0.1, 0.55]):  # the last jumps out of the window
        found = detector.detect(render_leds(RIG.left, np.array([p])))
        assert np.hypot(*(np.array([found.u, found.v]) - RIG.left.project(np.array([p]))[0])) < 0.2


def test_triangulation_with_the_true_calibration_meets_the_error_bound():
    rng = np.random.default_rng(5)
    errors = []
    for p in workspace_points(100, 2):
        a = LedDetector(roi=0).detect(render_leds(RIG.left, p[None], rng=rng))
        b = LedDetector(roi=0).detect(render_leds(RIG.right, p[None], rng=rng))
        errors.append(np.linalg.norm(triangulate(RIG, [a.u, a.v], [b.u, b.v]).point - p))
    errors = np.array(errors)
    assert np.sqrt(np.mean(errors ** 2)) < 0.001 and errors.max() < 0.003  # issue #7: 1 mm RMS, 3 mm max
    p = np.array([[0.0, 0.0, 0.57]])
    off_epipolar = RIG.right.project(p)[0] + [0.0, 15.0]  # 15 px off the epipolar line
    with pytest.raises(TriangulationError, match="reprojection"):
        triangulate(RIG, RIG.left.project(p)[0], off_epipolar)


def test_calibration_from_rendered_boards_recovers_the_rig():
    rng = np.random.default_rng(7)
    pairs = [(render_checkerboard(RIG.left, R, t, rng=rng), render_checkerboard(RIG.right, R, t, rng=rng))
             for R, t in board_poses(20, seed=2)]
    estimated = calibrate_stereo(pairs)
    assert estimated.rms < 0.5
    assert np.allclose(estimated.left.K, RIG.left.K, atol=3.0) and np.allclose(estimated.right.K, RIG.right.K, atol=3.0)
    R_true = RIG.right.R @ RIG.left.R.T
    T_true = RIG.right.t - R_true @ RIG.left.t
    assert np.allclose(estimated.right.R, R_true, atol=6e-3) and np.linalg.norm(estimated.right.t - T_true) < 2e-3
    # registered to contarm_base with the calibration LEDs, then tracking with estimated parameters only
    frames = [(render_leds(RIG.left, q[None], rng=rng), render_leds(RIG.right, q[None], rng=rng))
              for q in CALIBRATION_LEDS]
    registered = register_base(estimated, frames, CALIBRATION_LEDS)
    assert registered.base_residual < 0.001
    # the left camera's pose in contarm_base is recovered (the known transform of the rig)
    assert np.allclose(registered.left.R, RIG.left.R, atol=5e-3)
    camera_position = -registered.left.R.T @ registered.left.t
    assert np.linalg.norm(camera_position - (-RIG.left.R.T @ RIG.left.t)) < 0.003
    errors = []
    for p in workspace_points(60, 3):
        a = LedDetector(roi=0).detect(render_leds(RIG.left, p[None], rng=rng))
        b = LedDetector(roi=0).detect(render_leds(RIG.right, p[None], rng=rng))
        errors.append(np.linalg.norm(triangulate(registered, [a.u, a.v], [b.u, b.v]).point - p))
    assert np.sqrt(np.mean(np.square(errors))) < 0.002  # issue #7: 2 mm RMS with an estimated calibration


def test_rigid_transform_recovers_a_known_motion():
    rng = np.random.default_rng(0)
    source = rng.normal(size=(7, 3))
    angle = 0.7
    R = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    t = np.array([0.1, -0.2, 0.3])
    R_est, t_est, rms = rigid_transform(source, source @ R.T + t)
    assert np.allclose(R_est, R) and np.allclose(t_est, t) and rms < 1e-12


def test_calibration_file_round_trip_and_refusal(tmp_path):
    path = tmp_path / "stereo.yaml"
    RIG.to_yaml(path)
    back = StereoCalibration.from_yaml(path)
    assert np.allclose(back.right.R, RIG.right.R) and np.allclose(back.right.t, RIG.right.t)
    assert np.allclose(back.left.project(CALIBRATION_LEDS), RIG.left.project(CALIBRATION_LEDS))
    path.write_text(path.read_text().replace("rms_px", "rms").replace("R_left", "nope"))
    with pytest.raises(CalibrationError):
        StereoCalibration.from_yaml(path)
    with pytest.raises(CalibrationError, match="rotation"):
        Camera(RIG.left.K, RIG.left.dist, (640, 480), np.eye(3) * 2, np.zeros(3))


def test_frame_pairing_by_timestamp():
    pairer = FramePairer(max_skew=0.01)
    assert pairer.add("left", 1.000, "L1") is None
    assert pairer.add("right", 1.030, "R1") is None          # 30 ms apart: no pair
    assert pairer.add("left", 1.034, "L2") == (1.034, "L2", 1.030, "R1")
    assert pairer.add("right", 1.064, "R2") is None
    assert pairer.add("left", 1.060, "L3") == (1.060, "L3", 1.064, "R2")


def test_render_and_calibrate_command_lines(tmp_path):
    from contarm_vision.vision_cli import calibrate_main, render_main

    assert render_main(["boards", "--count", "20", "--seed", "1", "--out", str(tmp_path / "boards")]) == 0
    assert len(list((tmp_path / "boards").glob("left_*.png"))) == 20
    stereo = tmp_path / "stereo.yaml"
    assert calibrate_main(["stereo", "--images", str(tmp_path / "boards"), "--out", str(stereo)]) == 0
    assert render_main(["leds", "--calibration-leds", "--out", str(tmp_path / "leds")]) == 0
    assert calibrate_main(["base", "--calibration", str(stereo), "--images", str(tmp_path / "leds"),
                           "--out", str(stereo)]) == 0
    registered = StereoCalibration.from_yaml(stereo)
    assert registered.rms < 0.5 and registered.base_residual < 0.001
    point = np.array([[0.05, -0.02, 0.57]])
    assert np.allclose(registered.left.project(point), RIG.left.project(point), atol=1.0)
    # a directory without pairs, and a pair count that does not match the LEDs
    assert calibrate_main(["stereo", "--images", str(tmp_path), "--out", str(stereo)]) == 2
    assert calibrate_main(["base", "--calibration", str(stereo), "--images", str(tmp_path / "boards"),
                           "--out", str(stereo)]) == 2
