"""Star-tracking windows: where the tracker opens its N x N windows.

In tracking mode the sensor predicts each guide star's position in the
current frame from the previous frame's attitude and the gyro rate:

    C_prev_est = R(e) C_prev,          e ~ N(0, attitude_error_rad^2) per axis
    C_pred     = R(-omega_gyro dt) C_prev_est,
    omega_gyro = omega + gyro_bias_rad_s + N(0, gyro_noise_rad_s^2) per axis,

with C_prev = C_mid propagated back by the frame interval dt at the true
rate, R(v) the rotation by the rotation vector v.  The window is centred on
the projection of the star through C_pred; ``mode="truth"`` centres it on
the true mid-exposure position instead (controlled comparisons).

Window size policy (``window_px=None``): the paper uses 8-10 px at low rate
and "enlarges" it at high rate.  We take

    N = max(window_min_px, ceil(L + 6 sigma_psf + 2 * 3 sigma_pred) + 1)

with L the expected streak length and sigma_pred the 1-sigma prediction
error in px (attitude error and gyro noise over dt, bias included as a
systematic term), so the whole streak fits with 3-sigma margins.

Windows that leave the detector are **dropped** (every window is N x N and
the methods can batch); ``star_index`` says which guide stars were kept.

Window budget (``max_windows``): a real tracker processes a limited number of
windows per frame (its read-out and processing time per frame are fixed).  Of
the guide stars whose window fits on the detector it opens at most
``max_windows`` (0: every one), chosen by ``window_policy``:

* ``"brightest"``: the brightest (the guide stars come brightest first);
* ``"spread"``: spread over the field: the detector is cut into
  ceil(sqrt(max_windows))^2 equal cells and the cells are visited in turn
  (each round in the order of their brightest remaining star), each giving its
  brightest remaining star, until the budget is spent.

The stars the tracker is responsible for are ``n_assigned`` = min(budget,
guide stars in the field): the extraction rate's denominator (a star whose
window would leave the detector counts as not extracted).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ..core.errors import StarsmearError
from ..sim.attitude import AngularMotion, propagate
from ..sim.camera import project
from ..sim.sensor import Sensor

__all__ = ["TrackingConfig", "TrackingWindows", "WINDOW_POLICIES", "budget_select", "window_size_px", "plan_windows",
           "cut_windows", "streak_vectors_px"]


@dataclass(frozen=True, kw_only=True)
class TrackingConfig:
    """How the tracker predicts and sizes its windows.

    Parameters
    ----------
    window_px : int or None
        Fixed window size N; ``None`` applies the size policy.
    window_min_px : int
        Smallest window of the policy (the paper's low-rate 10 px).
    attitude_error_rad : float
        1-sigma per-axis error of the previous frame's attitude estimate.
    gyro_noise_rad_s : float
        1-sigma per-axis white noise of the gyro rate measurement.
    gyro_bias_rad_s : (3,) tuple
        Constant gyro bias (rad/s).
    max_windows : int
        Window budget per frame (0: no limit); see the module docstring.
    window_policy : {"brightest", "spread"}
        Which guide stars get the windows of the budget.
    """

    window_px: int | None = None
    window_min_px: int = 10
    attitude_error_rad: float = math.radians(5.0 / 3600.0)
    gyro_noise_rad_s: float = math.radians(0.01)
    gyro_bias_rad_s: tuple = (0.0, 0.0, 0.0)
    max_windows: int = 0
    window_policy: str = "brightest"
    _bias: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.window_px is not None and (int(self.window_px) != self.window_px
                                           or self.window_px < 3):
            raise StarsmearError(f"window_px must be a whole number >= 3, got {self.window_px!r}")
        if self.window_min_px < 3:
            raise StarsmearError("window_min_px must be at least 3")
        for name in ("attitude_error_rad", "gyro_noise_rad_s"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise StarsmearError(f"{name} must be finite and not negative, got {v!r}")
        b = np.asarray(self.gyro_bias_rad_s, dtype=float).reshape(-1)
        if b.shape != (3,) or not np.all(np.isfinite(b)):
            raise StarsmearError("gyro_bias_rad_s needs three finite components")
        object.__setattr__(self, "_bias", b)
        if (isinstance(self.max_windows, bool) or not isinstance(self.max_windows, int | float)
                or int(self.max_windows) != self.max_windows or self.max_windows < 0):
            raise StarsmearError(f"max_windows must be a whole number >= 0, got "
                                 f"{self.max_windows!r}")
        object.__setattr__(self, "max_windows", int(self.max_windows))
        if self.window_policy not in WINDOW_POLICIES:
            raise StarsmearError(f"window_policy must be one of {list(WINDOW_POLICIES)}, got "
                                 f"{self.window_policy!r}")


#: Which guide stars get the windows of a budget (see the module docstring).
WINDOW_POLICIES = ("brightest", "spread")


def budget_select(xy: np.ndarray, budget: int, policy: str, width_px: int,
                  height_px: int) -> np.ndarray:
    """Indices (ascending) of at most ``budget`` of the stars at ``xy`` (n, 2), given
    brightest first, chosen by ``policy`` (0: all)."""
    n = len(xy)
    if not budget or n <= budget:
        return np.arange(n)
    if policy == "brightest":
        return np.arange(budget)
    k = math.ceil(math.sqrt(budget))
    cx = np.clip((xy[:, 0] / width_px * k).astype(np.int64), 0, k - 1)
    cy = np.clip((xy[:, 1] / height_px * k).astype(np.int64), 0, k - 1)
    cells: dict[int, list[int]] = {}
    for i, c in enumerate(cy * k + cx):  # each cell's stars, brightest first
        cells.setdefault(int(c), []).append(i)
    queues = list(cells.values())
    chosen: list[int] = []
    while len(chosen) < budget:
        queues = sorted((q for q in queues if q), key=lambda q: q[0])
        for q in queues:
            chosen.append(q.pop(0))
            if len(chosen) == budget:
                break
    return np.sort(np.array(chosen, dtype=np.int64))


@dataclass(frozen=True, kw_only=True)
class TrackingWindows:
    """The windows of one frame.

    Attributes
    ----------
    window_px : int
        N.
    origins : (n, 2) int64
        Frame pixel (x0, y0) of each window's [0, 0].
    star_index : (n,) int64
        Index of the guide star of each window in the input list.
    centre_px : (n, 2)
        Predicted (or true) centre the window was opened on.
    true_px : (n, 2)
        True mid-exposure position (x, y) of the star.
    blur_px : (n, 2)
        Streak vectors end - start expected from the gyro rate (for FrameContext).
    omega_gyro_rad_s : (3,)
        The gyro-measured rate.
    n_assigned : int
        Guide stars the tracker is responsible for: min(budget, guide stars given).
    """

    window_px: int
    origins: np.ndarray
    star_index: np.ndarray
    centre_px: np.ndarray
    true_px: np.ndarray
    blur_px: np.ndarray
    omega_gyro_rad_s: np.ndarray
    n_assigned: int = -1

    def __post_init__(self) -> None:
        if self.n_assigned < 0:
            object.__setattr__(self, "n_assigned", len(self.star_index))


def streak_vectors_px(sensor: Sensor, C_mid, stars_icrs, omega_rad_s, exposure_s: float) -> np.ndarray:
    """Streak vectors (n, 2) px, end - start, of stars for a constant rate.

    Exact for the pinhole + distortion camera (projects the directions at
    -T/2 and +T/2); includes rotation about the boresight.
    """
    motion = AngularMotion.constant(omega_rad_s)
    Cs = propagate(np.asarray(C_mid, dtype=float), motion, np.array([-exposure_s / 2, exposure_s / 2]))
    u = np.asarray(stars_icrs, dtype=float).reshape(-1, 3)
    x0, y0 = project(sensor, u @ Cs[0].T)
    x1, y1 = project(sensor, u @ Cs[1].T)
    return np.stack([x1 - x0, y1 - y0], axis=-1)


def window_size_px(sensor: Sensor, config: TrackingConfig, *, omega_rad_s, exposure_s: float,
                   frame_interval_s: float) -> int:
    """Window size N of the policy (or the fixed ``config.window_px``)."""
    if config.window_px is not None:
        return int(config.window_px)
    f = sensor.focal_length_px
    w = np.asarray(omega_rad_s, dtype=float).reshape(3)
    L = math.hypot(w[0], w[1]) * exposure_s * f + abs(w[2]) * exposure_s * math.hypot(
        sensor.width_px, sensor.height_px) / 2
    pred = f * math.hypot(config.attitude_error_rad,
                          config.gyro_noise_rad_s * frame_interval_s)
    pred += f * float(np.hypot(*config._bias[:2])) * frame_interval_s / 3.0
    N = math.ceil(L + 6.0 * sensor.psf_sigma_px + 6.0 * pred) + 1
    return max(int(config.window_min_px), N)


def plan_windows(C_mid, stars_icrs, sensor: Sensor, *, omega_rad_s, exposure_s: float,
                 frame_interval_s: float, config: TrackingConfig | None = None,
                 mode: str = "predicted", rng=None) -> TrackingWindows:
    """Open the tracking windows of one frame.

    Parameters
    ----------
    C_mid : (3, 3) array
        True mid-exposure attitude (ICRS -> sensor).
    stars_icrs : (n, 3) array
        Guide stars' ICRS unit vectors.
    sensor : Sensor
    omega_rad_s : (3,) array
        True body rate (rad/s, sensor axes).
    exposure_s, frame_interval_s : float
        Exposure and time between frames (s).
    config : TrackingConfig or None
    mode : {"predicted", "truth"}
    rng : numpy.random.Generator, int or None

    Returns
    -------
    TrackingWindows
        Only windows entirely on the detector (the others are dropped).
    """
    if mode not in ("predicted", "truth"):
        raise StarsmearError(f"windows must be 'predicted' or 'truth', got {mode!r}")
    if not exposure_s > 0 or not frame_interval_s > 0:
        raise StarsmearError("exposure and frame interval must be positive")
    config = TrackingConfig() if config is None else config
    rng = np.random.default_rng(rng)
    C_mid = np.asarray(C_mid, dtype=float)
    u = np.asarray(stars_icrs, dtype=float).reshape(-1, 3)
    w = np.asarray(omega_rad_s, dtype=float).reshape(3)
    # the gyro draws are made in both modes so that the random stream does not
    # depend on the mode
    err = rng.normal(0.0, config.attitude_error_rad, size=3)
    w_gyro = w + config._bias + rng.normal(0.0, config.gyro_noise_rad_s, size=3)
    xt, yt = project(sensor, u @ C_mid.T)
    true_px = np.stack([xt, yt], axis=-1)
    if mode == "truth":
        centre = true_px
    else:
        C_prev = propagate(C_mid, AngularMotion.constant(w), -frame_interval_s)
        C_est = Rotation.from_rotvec(err).as_matrix() @ C_prev
        C_pred = Rotation.from_rotvec(-w_gyro * frame_interval_s).as_matrix() @ C_est
        xp, yp = project(sensor, u @ C_pred.T)
        centre = np.stack([xp, yp], axis=-1)
    N = window_size_px(sensor, config, omega_rad_s=w_gyro, exposure_s=exposure_s,
                       frame_interval_s=frame_interval_s)
    with np.errstate(invalid="ignore"):
        origins = np.floor(centre - (N - 1) / 2 + 0.5)
    inside = (np.all(np.isfinite(origins), axis=1) & (origins[:, 0] >= 0) & (origins[:, 1] >= 0)
              & (origins[:, 0] + N <= sensor.width_px) & (origins[:, 1] + N <= sensor.height_px))
    keep = np.flatnonzero(inside)
    keep = keep[budget_select(centre[keep], config.max_windows, config.window_policy,
                              sensor.width_px, sensor.height_px)]
    n_assigned = min(config.max_windows, len(u)) if config.max_windows else len(u)
    C_gyro_mid = C_mid if mode == "truth" else C_pred
    blur = streak_vectors_px(sensor, C_gyro_mid, u[keep], w_gyro, exposure_s)
    return TrackingWindows(window_px=N, origins=origins[keep].astype(np.int64), star_index=keep,
                           centre_px=centre[keep], true_px=true_px[keep], blur_px=blur,
                           omega_gyro_rad_s=w_gyro, n_assigned=n_assigned)


def cut_windows(image: np.ndarray, origins: np.ndarray, window_px: int) -> np.ndarray:
    """Cut (n, N, N) windows out of a frame image [y, x] (a copy, same dtype)."""
    image = np.asarray(image)
    o = np.asarray(origins, dtype=np.int64).reshape(-1, 2)
    N = int(window_px)
    if o.size and (o.min() < 0 or np.any(o[:, 0] + N > image.shape[1])
                   or np.any(o[:, 1] + N > image.shape[0])):
        raise StarsmearError("a window lies outside the image")
    ii = np.arange(N)
    return image[o[:, 1, None, None] + ii[None, :, None], o[:, 0, None, None] + ii[None, None, :]]
