"""Synthetic camera frames: LEDs as blurred blobs and checkerboards, with noise.

Like the paper's camera settings (low exposure, the LED bright on a dark
scene): background level, Gaussian read noise, an LED whose image is its disc
(physical radius over depth) convolved with the lens blur, clipped at 255.
"""
from __future__ import annotations

import cv2
import numpy as np

from contarm_vision.camera import Camera


def render_leds(camera: Camera, points: np.ndarray, led_radius: float = 0.0025, peak: float = 230.0,
                blur_px: float = 1.2, background: float = 12.0, noise_std: float = 2.0,
                rng: np.random.Generator | None = None) -> np.ndarray:
    """mono8 frame of LEDs at (N, 3) points [m] in contarm_base."""
    width, height = camera.size
    rng = rng or np.random.default_rng(0)
    # the dark frame: background + read noise, rounded and clipped to mono8 in one pass (cv2.randn into a
    # uint8 array saturates, i.e. rounds to nearest and clips), its seed drawn from `rng` so a frame is
    # still a function of it; five times faster than numpy's normals over 640 x 480 floats, which alone
    # took 9 ms a frame and kept cosserat_node from rendering two cameras at 30 fps
    image = np.empty((height, width), np.uint8)
    cv2.setRNGSeed(int(rng.integers(2 ** 31 - 1)))
    cv2.randn(image, background, noise_std)
    points = np.asarray(points, float).reshape(-1, 3)
    uv = camera.project(points)
    depth = camera.depth(points)
    blobs = []   # (window x0, x1, y0, y1 [px], centre u, v [px], sigma [px]) of each LED in view
    for (u, v), z in zip(uv, depth):
        if z <= 0:
            continue
        radius = max(0.5, camera.K[0, 0] * led_radius / z)
        sigma = np.hypot(blur_px, 0.5 * radius)  # disc ~ Gaussian of sigma r/2, convolved with the blur
        half = int(np.ceil(4 * sigma + radius))
        u0, v0 = int(round(u)), int(round(v))
        x0, x1 = max(0, u0 - half), min(width, u0 + half + 1)
        y0, y1 = max(0, v0 - half), min(height, v0 + half + 1)
        if x0 >= x1 or y0 >= y1:
            continue
        blobs.append((x0, x1, y0, y1, u, v, sigma))
    if blobs:
        # where an LED shines the frame is drawn again in floats (background + every blob + its own noise),
        # so the light is rounded once with its noise, as in a sensor, not added to an already rounded frame
        bx0, by0 = min(b[0] for b in blobs), min(b[2] for b in blobs)   # the box around every window
        bx1, by1 = max(b[1] for b in blobs), max(b[3] for b in blobs)
        light = np.zeros((by1 - by0, bx1 - bx0), float)
        drawn = np.zeros(light.shape, bool)
        for x0, x1, y0, y1, u, v, sigma in blobs:
            dx = np.arange(x0, x1)[None, :] - u   # only the blob's window, not the whole frame
            dy = np.arange(y0, y1)[:, None] - v
            window = np.s_[y0 - by0:y1 - by0, x0 - bx0:x1 - bx0]
            light[window] += (peak - background) * np.exp(-(dx ** 2 + dy ** 2) / (2 * sigma ** 2))
            drawn[window] = True
        lit = background + light[drawn] + rng.normal(0.0, noise_std, int(drawn.sum()))
        image[by0:by1, bx0:bx1][drawn] = np.clip(np.round(lit), 0, 255).astype(np.uint8)
    return image


# The default calibration board: 10 x 7 squares of 25 mm (9 x 6 inner corners). Squares across + down
# odd: the board does not look the same after a half turn (contarm_vision.calibrate)
BOARD_SQUARES = (10, 7)
BOARD_SQUARE_M = 0.025


def render_checkerboard(camera: Camera, R_board: np.ndarray, t_board: np.ndarray, squares=BOARD_SQUARES,
                        square: float = BOARD_SQUARE_M, blur_px: float = 0.8, noise_std: float = 2.0,
                        rng: np.random.Generator | None = None) -> np.ndarray:
    """mono8 frame of a checkerboard (squares across x, y of the board) at board -> base pose (R, t)."""
    width, height = camera.size
    rng = rng or np.random.default_rng(0)
    # every pixel's ray: undistort, then intersect the board plane (board frame z = 0)
    xs, ys = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    normalised = camera.undistort(np.stack([xs.ravel(), ys.ravel()], axis=1))
    rays_cam = np.column_stack([normalised, np.ones(len(normalised))])
    # camera frame -> board frame: x_b = R_b^T (R_c^T (x_c - t_c) - t_b)
    R_cb = R_board.T @ camera.R.T
    origin = R_board.T @ (camera.R.T @ (-camera.t) - t_board)
    dirs = rays_cam @ R_cb.T
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -origin[2] / dirs[:, 2]
    hit = origin[None, :2] + s[:, None] * dirs[:, :2]
    i, j = np.floor(hit[:, 0] / square), np.floor(hit[:, 1] / square)
    inside = (s > 0) & (i >= -1) & (i <= squares[0]) & (j >= -1) & (j <= squares[1])
    white = ((i + j) % 2 == 0)
    value = np.where(inside, np.where(white | (i < 0) | (j < 0) | (i >= squares[0]) | (j >= squares[1]),
                                      220.0, 25.0), 90.0)
    image = value.reshape(height, width)
    if blur_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_px)
    image = image + rng.normal(0.0, noise_std, image.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


def board_corners(squares=BOARD_SQUARES, square: float = BOARD_SQUARE_M) -> np.ndarray:
    """Inner corners in the board frame, in OpenCV's findChessboardCorners order (rows of x)."""
    nx, ny = squares[0] - 1, squares[1] - 1
    grid = np.mgrid[1:nx + 1, 1:ny + 1].T.reshape(-1, 2) * square
    return np.column_stack([grid, np.zeros(len(grid))])
