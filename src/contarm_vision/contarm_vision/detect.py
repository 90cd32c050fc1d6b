"""LED detection in one frame: blur, threshold, connected components, intensity-weighted
sub-pixel centroid. No blob, or several plausible ones anywhere in the frame, is reported,
not guessed.

With `roi` the centroid is taken in a window that follows the LED, but the whole
frame is still searched for a second plausible blob: two raise. That is the safer
choice: a second blob of the same size and brightness may be the LED itself (the
window having locked onto a reflection or a lamp), and a wrong position that looks
plausible is worse for a closed loop than a missing one, which the planner and the
diagnostics see.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


class DetectionError(ValueError):
    """No LED, or more than one plausible LED, in the frame."""


@dataclass
class Detection:
    u: float
    v: float
    area: int
    peak: int


@dataclass
class LedDetector:
    """The one bright LED in a mono8 frame: blur, threshold, the connected blob's centroid.

    Parameters
    ----------
    threshold : int
        Grey level a pixel must exceed after blurring.
    min_area, max_area : int
        Blob sizes taken for the LED [px].
    blur_px : float
        Gaussian blur sigma [px].
    roi : int
        Half-size of the window that follows the LED [px]; 0 = always the whole frame.

    `detect(image)` returns a Detection (u, v [px], area [px], peak grey level) and raises
    DetectionError for no LED, or for more than one plausible blob (a reflection).
    """
    threshold: int = 100          # grey level after blurring
    min_area: int = 3             # [px]
    max_area: int = 5000          # [px]
    blur_px: float = 1.0
    roi: int = 64                 # half-size of the window that follows the LED; 0 = whole frame

    def __post_init__(self) -> None:
        if not 0 < self.threshold < 255 or self.min_area < 1 or self.max_area < self.min_area:
            raise ValueError("need 0 < threshold < 255 and 1 <= min_area <= max_area")
        self.last: tuple[float, float] | None = None

    def detect(self, image: np.ndarray) -> Detection:
        if image.ndim != 2 or image.dtype != np.uint8:
            raise DetectionError(f"need a mono8 image, got {image.dtype} {image.shape}")
        x0 = y0 = 0
        frame = image
        if self.roi and self.last is not None:
            h, w = image.shape
            x0, y0 = max(0, int(self.last[0]) - self.roi), max(0, int(self.last[1]) - self.roi)
            frame = image[y0:min(h, int(self.last[1]) + self.roi), x0:min(w, int(self.last[0]) + self.roi)]
        try:
            found = self._detect(frame, whole=frame is image)
        except DetectionError:
            if frame is image:
                self.last = None
                raise
            found = self._detect(image)  # lost in the window: search the whole frame once
            x0 = y0 = 0
        else:
            if frame is not image:
                blobs = self._count_blobs(image)
                if blobs > 1:   # followed one, but another plausible blob is elsewhere: ambiguous
                    self.last = None
                    raise DetectionError(f"{blobs} plausible LED blobs (one outside the tracking window)")
        found.u += x0
        found.v += y0
        self.last = (found.u, found.v)
        return found

    @property
    def _blur_radius(self) -> int:
        """[px] half the Gaussian kernel's size: OpenCV's own choice for a uint8 image and this sigma
        (ksize = round(6 sigma + 1), odd), passed explicitly so that both searches use one kernel."""
        return (int(round(6.0 * self.blur_px + 1.0)) | 1) // 2 if self.blur_px > 0 else 0

    def _blobs(self, image: np.ndarray):
        """(labels, stats, indices of the plausible blobs) of the thresholded, blurred image."""
        r = self._blur_radius
        smooth = cv2.GaussianBlur(image, (2 * r + 1, 2 * r + 1), self.blur_px) if r else image
        _, mask = cv2.threshold(smooth, self.threshold, 255, cv2.THRESH_BINARY)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        plausible = [k for k in range(1, count) if self.min_area <= stats[k, cv2.CC_STAT_AREA] <= self.max_area]
        return labels, stats, plausible

    def _count_blobs(self, image: np.ndarray) -> int:
        """The plausible blobs in the whole frame, as `_blobs` counts them, searched only where one can
        be. The blur is a weighted mean (weights >= 0, summing to 1), so a blurred pixel above the
        threshold has a raw pixel above it within the kernel's radius r: outside the raw bright
        pixels' bounding box grown by 2r + 1 the blurred frame is dark, and inside it, away from its
        edges by r, it equals the whole frame's blur (near an edge both are dark: their kernels see
        only pixels more than r from any bright one). So the blobs of that window are the frame's.
        One LED in 640x480: a 20x20 px window instead of the frame (a frame's connected components
        take milliseconds)."""
        bright = cv2.findNonZero(cv2.threshold(image, self.threshold, 255, cv2.THRESH_BINARY)[1])
        if bright is None:
            return 0
        x, y, w, h = cv2.boundingRect(bright)
        grow = 2 * self._blur_radius + 1
        top, left = max(0, y - grow), max(0, x - grow)
        window = image[top:min(image.shape[0], y + h + grow), left:min(image.shape[1], x + w + grow)]
        return len(self._blobs(window)[2])

    def _detect(self, image: np.ndarray, whole: bool = True) -> Detection:
        labels, stats, blobs = self._blobs(image)
        if not blobs:
            raise DetectionError("no LED blob above the threshold")
        if len(blobs) > 1:
            raise DetectionError(f"{len(blobs)} plausible LED blobs")
        k = blobs[0]
        x, y, w, h = (stats[k, c] for c in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH,
                                              cv2.CC_STAT_HEIGHT))
        pad = 3  # the blob's skirt below the threshold carries weight too
        if not whole and (x < pad or y < pad or x + w > image.shape[1] - pad or y + h > image.shape[0] - pad):
            raise DetectionError("the LED left the window")  # a cut blob would bias the centroid
        ys, xs = slice(max(0, y - pad), y + h + pad), slice(max(0, x - pad), x + w + pad)
        patch = image[ys, xs].astype(float)
        background = float(np.median(image[ys, xs][labels[ys, xs] == 0])) if np.any(labels[ys, xs] == 0) else 0.0
        weight = np.clip(patch - background, 0.0, None)
        total = weight.sum()
        if total <= 0:
            raise DetectionError("LED blob without contrast")
        gy, gx = np.mgrid[ys.start:ys.start + patch.shape[0], xs.start:xs.start + patch.shape[1]]
        return Detection(float((weight * gx).sum() / total), float((weight * gy).sum() / total),
                         int(stats[k, cv2.CC_STAT_AREA]), int(image[ys, xs].max()))
