"""Stereo calibration from checkerboard pairs, and registration to contarm_base from LEDs.

calibrate_stereo: each camera's K and distortion (cv2.calibrateCamera), then the
pair's R, T (cv2.stereoCalibrate, intrinsics fixed); the left camera is the
reference until registered. register_base: the calibration LEDs (4 on the
camera box, 3 on the actuation box) at known contarm_base positions, lit one at
a time, triangulated in the left camera's frame; the rigid transform that maps
them onto the known positions (Kabsch / Umeyama without scale) is the left
camera's pose; the residual is the RMS distance left.
"""
from __future__ import annotations

import cv2
import numpy as np

from contarm_vision.camera import CalibrationError, Camera, StereoCalibration
from contarm_vision.detect import LedDetector
from contarm_vision.render import board_corners
from contarm_vision.stereo import triangulate

CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)


def find_corners(image: np.ndarray, squares=(9, 7)) -> np.ndarray | None:
    pattern = (squares[0] - 1, squares[1] - 1)
    found, corners = cv2.findChessboardCorners(image, pattern)
    if not found:
        return None
    return cv2.cornerSubPix(image, corners, (5, 5), (-1, -1), CRITERIA).reshape(-1, 2)


def calibrate_stereo(pairs, squares=(9, 7), square: float = 0.025) -> StereoCalibration:
    """pairs: (left mono8, right mono8) frames of the same board pose."""
    objects, left_points, right_points = [], [], []
    size = None
    for left, right in pairs:
        a, b = find_corners(left, squares), find_corners(right, squares)
        if a is None or b is None:
            continue
        size = (left.shape[1], left.shape[0])
        objects.append(board_corners(squares, square).astype(np.float32))
        left_points.append(a.astype(np.float32))
        right_points.append(b.astype(np.float32))
    if len(objects) < 5:
        raise CalibrationError(f"the board was found in both images of {len(objects)} pairs; need at least 5")
    flags = cv2.CALIB_FIX_K3
    _, K1, d1, _, _ = cv2.calibrateCamera(objects, left_points, size, None, None, flags=flags)
    _, K2, d2, _, _ = cv2.calibrateCamera(objects, right_points, size, None, None, flags=flags)
    # then everything together, from the single-camera answers
    rms, K1, d1, K2, d2, R, T, _, _ = cv2.stereoCalibrate(objects, left_points, right_points, K1, d1, K2, d2,
                                                          size, flags=cv2.CALIB_USE_INTRINSIC_GUESS | flags,
                                                          criteria=CRITERIA)
    left = Camera(K1, d1.reshape(-1)[:5], size, np.eye(3), np.zeros(3))
    right = Camera(K2, d2.reshape(-1)[:5], size, R, T.reshape(3))
    return StereoCalibration(left, right, float(rms))


def rigid_transform(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(R, t, rms) with target ~ R source + t (Kabsch)."""
    source, target = np.asarray(source, float), np.asarray(target, float)
    if source.shape != target.shape or len(source) < 3:
        raise CalibrationError("need at least 3 matching points")
    cs, ct = source.mean(axis=0), target.mean(axis=0)
    U, _, Vt = np.linalg.svd((source - cs).T @ (target - ct))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    t = ct - R @ cs
    rms = float(np.sqrt(np.mean(np.sum((source @ R.T + t - target) ** 2, axis=1))))
    return R, t, rms


def register_base(calibration: StereoCalibration, frames, known: np.ndarray,
                  detector_factory=LedDetector) -> StereoCalibration:
    """frames: one (left, right) pair per calibration LED, lit alone; known: (n, 3) in contarm_base."""
    camera_points = []
    for left, right in frames:
        a = detector_factory(roi=0).detect(left)
        b = detector_factory(roi=0).detect(right)
        camera_points.append(triangulate(calibration, [a.u, a.v], [b.u, b.v], gate_px=5.0).point)
    # the calibration's frame is the left camera's; find base -> camera
    R_cb, t_cb, rms = rigid_transform(np.asarray(known, float), np.array(camera_points))
    left = calibration.left
    right = calibration.right
    R_lr = right.R @ left.R.T
    T_lr = right.t - R_lr @ left.t
    new_left = Camera(left.K, left.dist, left.size, R_cb, t_cb)
    new_right = Camera(right.K, right.dist, right.size, R_lr @ R_cb, R_lr @ t_cb + T_lr)
    return StereoCalibration(new_left, new_right, calibration.rms, rms)
