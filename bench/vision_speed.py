"""Stereo LED tracking on rendered 640x480 pairs (the default rig: baseline 0.2 m, LED 0.7-0.95 m away).

- Accuracy over the arm's workspace (x, y in +-0.2 m, z 0.5-0.6 m, 300 points): 3D error RMS and max
  with the true calibration and with one estimated from 20 rendered checkerboard pairs and registered
  with the 7 calibration LEDs.
- Speed: frame pairs per second on one core (detection in both frames with the ROI that follows
  the LED, triangulation, gate), on a moving LED; rendering is not timed.
Goals (issue #7): RMS <= 1 mm, max <= 3 mm; estimated calibration RMS <= 2 mm; >= 90 pairs/s.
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
    left, right = LedDetector(), LedDetector()
    started = time.perf_counter()
    for _ in range(3):
        for a, b in video:
            da, db = left.detect(a), right.detect(b)
            triangulate(registered, [da.u, da.v], [db.u, db.v])
    rate = 3 * len(video) / (time.perf_counter() - started)
    return {"true_calibration": true, "estimated_calibration": est, "stereo_rms_px": round(estimated.rms, 4),
            "base_residual_mm": round(registered.base_residual * 1000, 4), "calibration_s": round(calibration_s, 2),
            "pairs_per_s_one_core": round(rate, 1), "image": [640, 480], "points": len(points),
            "goals": {"rms_mm_max": 1.0, "max_mm_max": 3.0, "estimated_rms_mm_max": 2.0, "pairs_per_s_min": 90}}
