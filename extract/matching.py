"""Matching detections to a frame's truth: recall, false alarms and centroid errors."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["FrameMatch", "match_truth"]


@dataclass(frozen=True, kw_only=True)
class FrameMatch:
    """Detections matched to a frame's truth.

    Attributes
    ----------
    n_guide : int
        Guide stars on the frame.
    n_found : int
        Guide stars with a detection within the radius.
    n_false : int
        Detections within the radius of no truth star at all (guide or not).
    error_px : (n_found,) array
        Centroid error of each found guide star (px).
    """

    n_guide: int
    n_found: int
    n_false: int
    error_px: np.ndarray

    @property
    def recall(self) -> float:
        return self.n_found / self.n_guide if self.n_guide else float("nan")


def match_truth(x, y, truth: np.ndarray, *, radius_px: float = 2.0) -> FrameMatch:
    """Match detections (x, y) to truth rows (X, Y, GUIDE) by nearest neighbour.

    A guide star is found when a detection lies within ``radius_px`` of its
    mid-exposure position; a detection is false when no truth star (guide or
    fainter) lies within ``radius_px``.
    """
    pts = np.stack([np.asarray(x, float), np.asarray(y, float)], axis=1).reshape(-1, 2)
    tru = np.stack([truth["X"], truth["Y"]], axis=1).reshape(-1, 2)
    guide = truth["GUIDE"] == 1
    if len(pts) == 0:
        return FrameMatch(n_guide=int(guide.sum()), n_found=0, n_false=0, error_px=np.zeros(0))
    dist, _ = cKDTree(pts).query(tru[guide], distance_upper_bound=radius_px)
    found = np.isfinite(dist)
    near, _ = cKDTree(tru).query(pts, distance_upper_bound=radius_px) if len(tru) else (
        np.full(len(pts), np.inf), None)
    return FrameMatch(n_guide=int(guide.sum()), n_found=int(found.sum()),
                      n_false=int(np.sum(~np.isfinite(near))), error_px=dist[found])
