"""Stereo LED tracking on rendered 640x480 pairs (the default rig: baseline 0.2 m, LED 0.7-0.95 m away).

- Accuracy over the arm's workspace (x, y in +-0.2 m, z 0.5-0.6 m, 300 points): 3D error RMS and max
  with the true calibration and with one estimated from 20 rendered checkerboard pairs and registered
  with the 7 calibration LEDs.
- Speed: frame pairs per second on one core (detection in both frames with the ROI that follows
  the LED, triangulation, gate), on a moving LED; rendering is not timed there. Beside it, the same
  with the check for a second LED as it was (blur and label the whole frame: 3.2 ms a frame), where
  the detector now searches only around the pixels above the threshold (the same count, tested).
- Rendering: ms per 640x480 frame of render_leds (what cosserat_node's cameras cost per sample, two
  frames in each 30 ms sample beside the rod), against the same frame drawn the plain numpy way (the
  renderer before: a float frame, numpy normals, round and clip: 7-9 ms, which kept the simulator from
  holding 33 Hz with two cameras).
Goals (issue #7): RMS <= 1 mm, max <= 3 mm; estimated calibration RMS <= 2 mm; >= 90 pairs/s;
rendering: two frames well inside a 30 ms sample (<= 5 ms a frame).
"""
from __future__ import annotations

import time

import numpy as np


def _errors(calibration, rig, points, rng):
    from contarm_vision.detect import LedDetector
    from contarm_vision.render import render_leds
    from contarm_vision.stereo import triangulate

    errors = []
    for p in points:
        a = LedDetector(roi=0).detect(render_leds(rig.left, p[None], rng=rng))
        b = LedDetector(roi=0).detect(render_leds(rig.right, p[None], rng=rng))
        errors.append(np.linalg.norm(triangulate(calibration, [a.u, a.v], [b.u, b.v]).point - p))
    mm = np.array(errors) * 1000
    return {"rms_mm": round(float(np.sqrt(np.mean(mm ** 2))), 4), "max_mm": round(float(mm.max()), 4)}


def _numpy_frame(camera, point, rng, led_radius=0.0025, peak=230.0, blur_px=1.2, background=12.0, noise_std=2.0):
    """The peer: render_leds's frame drawn the plain numpy way (whole-frame float normals, round, clip)."""
    width, height = camera.size
    image = np.full((height, width), background, float)
    (u, v), z = camera.project(point[None])[0], camera.depth(point[None])[0]
    radius = max(0.5, camera.K[0, 0] * led_radius / z)
    sigma = np.hypot(blur_px, 0.5 * radius)
    half = int(np.ceil(4 * sigma + radius))
    x0, x1 = max(0, int(round(u)) - half), min(width, int(round(u)) + half + 1)
    y0, y1 = max(0, int(round(v)) - half), min(height, int(round(v)) + half + 1)
    dx, dy = np.arange(x0, x1)[None, :] - u, np.arange(y0, y1)[:, None] - v
    image[y0:y1, x0:x1] += (peak - background) * np.exp(-(dx ** 2 + dy ** 2) / (2 * sigma ** 2))
    image += rng.normal(0.0, noise_std, image.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


def _ms_per_frame(draw, points, repeats=3) -> float:
    draw(points[0])
    started = time.perf_counter()
    for _ in range(repeats):
        for p in points:
            draw(p)
    return (time.perf_counter() - started) / (repeats * len(points)) * 1000


def run() -> dict:
    import cv2

    from contarm_vision.calibrate import calibrate_stereo, register_base
    from contarm_vision.detect import LedDetector
    from contarm_vision.render import render_checkerboard, render_leds
    from contarm_vision.rig import CALIBRATION_LEDS, board_poses, default_rig
    from contarm_vision.stereo import triangulate

    cv2.setNumThreads(1)
    rig = default_rig()
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-0.2, 0.2, 300), rng.uniform(-0.2, 0.2, 300), rng.uniform(0.5, 0.6, 300)])
    true = _errors(rig, rig, points, rng)
    pairs = [(render_checkerboard(rig.left, R, t, rng=rng), render_checkerboard(rig.right, R, t, rng=rng))
             for R, t in board_poses(20, seed=2)]
    started = time.perf_counter()
    estimated = calibrate_stereo(pairs)
    frames = [(render_leds(rig.left, q[None], rng=rng), render_leds(rig.right, q[None], rng=rng))
              for q in CALIBRATION_LEDS]
    registered = register_base(estimated, frames, CALIBRATION_LEDS)
    calibration_s = time.perf_counter() - started
    est = _errors(registered, rig, points, rng)
    # speed on a moving LED (a circle of 100 mm, 200 frames), pre-rendered
    path = [np.array([0.1 * np.cos(a), 0.1 * np.sin(a), 0.579]) for a in np.linspace(0, 2 * np.pi, 200)]
    video = [(render_leds(rig.left, p[None], rng=rng), render_leds(rig.right, p[None], rng=rng)) for p in path]

    class WholeFrameCheck(LedDetector):
        """The check for a second LED as it was: blur and label the whole frame every time."""

        def _count_blobs(self, image):
            return len(self._blobs(image)[2])

    def pairs_per_s(detector_type) -> float:
        left, right = detector_type(), detector_type()
        started = time.perf_counter()
        for _ in range(3):
            for a, b in video:
                da, db = left.detect(a), right.detect(b)
                triangulate(registered, [da.u, da.v], [db.u, db.v])
        return 3 * len(video) / (time.perf_counter() - started)

    rate, rate_whole_frame = pairs_per_s(LedDetector), pairs_per_s(WholeFrameCheck)
    render_ms = _ms_per_frame(lambda p: render_leds(rig.left, p[None], rng=rng), path[:50])
    numpy_ms = _ms_per_frame(lambda p: _numpy_frame(rig.left, p, rng), path[:50])
    return {"true_calibration": true, "estimated_calibration": est, "stereo_rms_px": round(estimated.rms, 4),
            "base_residual_mm": round(registered.base_residual * 1000, 4), "calibration_s": round(calibration_s, 2),
            "pairs_per_s_one_core": round(rate, 1),
            "pairs_per_s_one_core_whole_frame_check": round(rate_whole_frame, 1),
            "image": [640, 480], "points": len(points),
            "render_ms_per_frame": {"render_leds": round(render_ms, 3), "plain_numpy": round(numpy_ms, 3)},
            "goals": {"rms_mm_max": 1.0, "max_mm_max": 3.0, "estimated_rms_mm_max": 2.0, "pairs_per_s_min": 90,
                      "render_ms_per_frame_max": 5.0}}
