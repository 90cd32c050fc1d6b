"""Pinhole cameras with distortion (OpenCV's model), and the stereo calibration file.

A Camera maps points in contarm_base [m] to pixels: x_c = R x + t, then K and
the distortion (k1, k2, p1, p2, k3). The calibration YAML holds each camera's
K, distortion and image size, the right camera's pose relative to the left
(R, T: x_right = R x_left + T), the RMS reprojection error, and the
left camera's pose in contarm_base with its registration residual.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml


class CalibrationError(ValueError):
    """A calibration file or parameter set that cannot be used."""


@dataclass
class Camera:
    K: np.ndarray              # 3x3 intrinsics [px]
    dist: np.ndarray           # (5,) k1 k2 p1 p2 k3
    size: tuple[int, int]      # (width, height) [px]
    R: np.ndarray              # 3x3, contarm_base -> camera
    t: np.ndarray              # (3,) [m]

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, float).reshape(3, 3)
        self.dist = np.asarray(self.dist, float).reshape(-1)
        self.R = np.asarray(self.R, float).reshape(3, 3)
        self.t = np.asarray(self.t, float).reshape(3)
        if self.dist.shape != (5,):
            raise CalibrationError(f"distortion needs 5 coefficients, got {self.dist.size}")
        if not (self.K[0, 0] > 0 and self.K[1, 1] > 0 and np.allclose(self.K[2], [0, 0, 1])):
            raise CalibrationError("K must have positive focal lengths and a last row 0 0 1")
        if not np.allclose(self.R @ self.R.T, np.eye(3), atol=1e-6) or np.linalg.det(self.R) < 0:
            raise CalibrationError("R is not a rotation")
        if len(self.size) != 2 or min(self.size) <= 0:
            raise CalibrationError(f"image size must be (width, height) > 0, got {self.size}")
        for name in ("K", "dist", "R", "t"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise CalibrationError(f"{name} is not finite")

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points in contarm_base -> (N, 2) pixels."""
        points = np.asarray(points, float).reshape(-1, 3)
        if len(points) == 0:
            return np.zeros((0, 2))
        rvec, _ = cv2.Rodrigues(self.R)
        uv, _ = cv2.projectPoints(np.asarray(points, float).reshape(-1, 1, 3), rvec, self.t, self.K, self.dist)
        return uv.reshape(-1, 2)

    def depth(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, float).reshape(-1, 3) @ self.R.T + self.t)[:, 2]

    def projection_matrix(self) -> np.ndarray:
        """3x4 P = [R | t] for undistorted, normalised coordinates."""
        return np.hstack([self.R, self.t[:, None]])

    def undistort(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) pixels -> (N, 2) normalised image coordinates (distortion removed)."""
        return cv2.undistortPoints(np.asarray(uv, float).reshape(-1, 1, 2), self.K, self.dist).reshape(-1, 2)


def look_at(position, target, up=(0.0, 0.0, -1.0)) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of a camera at `position` looking at `target` (contarm_base -> camera; y down)."""
    position, target = np.asarray(position, float), np.asarray(target, float)
    z = target - position
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ position


@dataclass
class StereoCalibration:
    left: Camera
    right: Camera
    rms: float = float("nan")                  # [px] stereo reprojection RMS
    base_residual: float = float("nan")        # [m] registration residual of the base transform

    def to_yaml(self, path: Path) -> None:
        R = self.right.R @ self.left.R.T
        T = self.right.t - R @ self.left.t
        data = {"left": _camera_dict(self.left), "right": _camera_dict(self.right),
                "stereo": {"R": R.tolist(), "T": T.tolist(), "rms_px": float(self.rms)},
                "base": {"R_left": self.left.R.tolist(), "t_left": self.left.t.tolist(),
                         "residual_m": float(self.base_residual)}}
        Path(path).write_text(yaml.safe_dump(data, sort_keys=False))

    @classmethod
    def from_yaml(cls, path: Path) -> "StereoCalibration":
        try:
            data = yaml.safe_load(Path(path).read_text())
            R_left = np.array(data["base"]["R_left"], float)
            t_left = np.array(data["base"]["t_left"], float)
            R = np.array(data["stereo"]["R"], float)
            T = np.array(data["stereo"]["T"], float)
            left = Camera(data["left"]["K"], data["left"]["dist"], tuple(data["left"]["size"]), R_left, t_left)
            right = Camera(data["right"]["K"], data["right"]["dist"], tuple(data["right"]["size"]), R @ R_left,
                           R @ t_left + T)
            return cls(left, right, float(data["stereo"].get("rms_px", "nan")),
                       float(data["base"].get("residual_m", "nan")))
        except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as error:
            raise CalibrationError(f"{path}: {error}") from None


def _camera_dict(camera: Camera) -> dict:
    return {"K": camera.K.tolist(), "dist": camera.dist.tolist(), "size": list(camera.size)}
