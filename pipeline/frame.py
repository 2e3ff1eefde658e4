"""What flows through the pipeline: one frame's typed data, filled in stage by stage.

A :class:`FrameData` starts with what the world gives (the scene, or a frame
read from disk, the randomness, the time since the previous frame) and each
stage returns a copy with its own fields filled (``dataclasses.replace``):

==============  =======================  =====================================
field           type                     filled by
==============  =======================  =====================================
``scene``       sim.scene.Scene          the caller (truth input)
``frame``       sim.frame.Frame          ``render`` or the caller (a FITS file)
``guide``       :class:`GuideStars`      ``guide`` / ``guide_from_truth``
``plan``        TrackingWindows          ``track``
``windows``     :class:`Windows`         ``render_windows`` / ``cut_windows``
``extractions`` (:class:`Extraction`,)   ``extract``
``scores``      (FrameScore,)            ``score`` (``score_lis``: LisScore)
``solution``    extract.lis.LisSolution  ``lost_in_space``
``prior``       loop.TrackState          the tracking loop (the previous frame's)
``estimate``    loop.TrackState          ``attitude`` (None: tracking failed)
==============  =======================  =====================================

The next stages (blind detection, identification, attitude, rate) add their
own fields the same way.  Nothing here is a dict: every result has a fixed
type, and the truth used for scoring is the rendered frame's own
(:class:`Windows.truth`, rows of :data:`sim.frame.TRUTH_DTYPE`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import StarsmearError
from ..extract.context import FrameContext
from ..extract.tracking import TrackingWindows
from ..sim.frame import Frame
from ..sim.scene import Scene, scene_sensor
from ..sim.sensor import Sensor

__all__ = ["FrameData", "GuideStars", "Windows", "Extraction"]


@dataclass(frozen=True, kw_only=True, eq=False)
class GuideStars:
    """The stars the tracker follows in one frame, brightest first.

    ids : (n,) int64 catalog ids (HIP)
    u_icrs : (n, 3) ICRS unit vectors at the frame's epoch
    vmag : (n,) V magnitudes
    rows : (n,) int64 rows of ``scene.stars``, or None when the stars come from a
        frame's TRUTH table
    """

    ids: np.ndarray
    u_icrs: np.ndarray
    vmag: np.ndarray
    rows: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.ids)


@dataclass(frozen=True, kw_only=True, eq=False)
class Windows:
    """The tracking windows of one frame, as the extractors see them, with their truth.

    pixels : (n, N, N) grey levels (uint16), [k, y, x]
    origins : (n, 2) int64 detector (x, y) of each window's [0, 0]
    star_index : (n,) index into the frame's :class:`GuideStars` of each window's star
    truth : (n,) rows of sim.frame.TRUTH_DTYPE: the renderer's truth of each window's
        guide star (:func:`sim.render.star_truth`, or the frame's TRUTH table; a row
        of NaN positions where a frame's table has no row for the star)
    ctx : what the extractors may know (sensor, exposure, the gyro's streak)
    """

    pixels: np.ndarray
    origins: np.ndarray
    star_index: np.ndarray
    truth: np.ndarray
    ctx: FrameContext

    @property
    def window_px(self) -> int:
        return int(self.pixels.shape[-1])

    def __len__(self) -> int:
        return len(self.origins)


@dataclass(frozen=True, kw_only=True, eq=False)
class Extraction:
    """One method's detections in one frame's windows.

    detections : (n,) rows of extract.detections.DETECTION_DTYPE, one per window
    time_s : wall time of the extraction alone (the paper's timing)
    """

    method: str
    detections: np.ndarray
    time_s: float


@dataclass(frozen=True, kw_only=True, eq=False)
class FrameData:
    """One frame's life in the pipeline (see the module docstring for who fills what).

    Parameters
    ----------
    sensor : Sensor, optional
        The sensor that recorded (or records) the frame; default: the scene's
        or the frame's own (a different one is refused).
    rng : numpy.random.Generator, int or None
        The frame's randomness: every stage that draws takes from it, in
        pipeline order (normalised once with ``numpy.random.default_rng``).
    index : int
        Frame number in its sequence.
    frame_interval_s : float
        Time since the previous frame (the tracker's prediction span).
    scene : Scene or None
        The truth input, for frames that are simulated.
    frame : Frame or None
        A full rendered (or read) frame.
    """

    sensor: Sensor | None = None
    rng: np.random.Generator | int | None = None
    index: int = 0
    frame_interval_s: float = 0.1
    scene: Scene | None = None
    frame: Frame | None = None
    guide: GuideStars | None = None
    plan: TrackingWindows | None = None
    windows: Windows | None = None
    extractions: tuple[Extraction, ...] = ()
    scores: tuple = ()
    solution: object | None = None
    prior: object | None = None
    estimate: object | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.rng, np.random.Generator):
            object.__setattr__(self, "rng", np.random.default_rng(self.rng))
        sensor = self.sensor
        if self.scene is not None:
            sensor = scene_sensor(self.scene, sensor) if (sensor or self.scene.sensor) else None
        if sensor is None and self.frame is not None:
            sensor = self.frame.sensor
        if sensor is None:
            raise StarsmearError("a frame needs a sensor (give one, or a scene built with one)")
        object.__setattr__(self, "sensor", sensor)

    @property
    def exposure_s(self) -> float:
        return self.scene.exposure_s if self.scene is not None else self.frame.exposure_s

    @property
    def attitude(self) -> np.ndarray:
        """True mid-exposure attitude (ICRS -> sensor)."""
        return self.scene.attitude if self.scene is not None else self.frame.attitude_mid

    @property
    def rate_rad_s(self) -> np.ndarray:
        """True body rate at mid-exposure (rad/s, sensor axes)."""
        motion = self.scene.motion if self.scene is not None else self.frame.motion
        return np.asarray(motion.rate_rad_s, dtype=float)
