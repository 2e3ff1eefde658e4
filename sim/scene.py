"""What a frame looks at: attitude, motion, exposure, epoch and the stars in the field.

A :class:`Scene` is referenced to its own mid-exposure: ``attitude`` is the
ICRS -> sensor matrix at t = 0 and ``motion`` gives omega(t) with t in
seconds from that instant.  :func:`scene_sequence` builds the scenes of a
continuous rotation (frame k at t_k = k * interval, attitude propagated,
motion time-shifted, epoch advanced).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from ..core.conventions import DEFAULT_EPOCH, DEFAULT_GUIDE_MAG_RANGE
from ..core.errors import StarsmearError
from .attitude import AngularMotion, attitude_from_radec_roll, propagate
from .camera import unproject
from .field import FieldStars
from .sensor import Sensor

__all__ = ["Scene", "scene_sequence", "sequence_attitudes", "sequence_times", "span_s",
           "scene_sensor", "shift_motion", "epoch_plus"]

log = logging.getLogger(__name__)



def shift_motion(motion, t0_s: float):
    """The same motion with its time origin moved to ``t0_s``: omega'(t) = omega(t + t0)."""
    return motion.shifted(t0_s)


def epoch_plus(epoch: str, dt_s: float) -> str:
    """ISO-8601 UTC ``epoch`` advanced by ``dt_s`` seconds (microsecond precision)."""
    if dt_s == 0:
        return epoch
    import warnings

    from astropy.time import TimeDelta
    from erfa import ErfaWarning

    from ..catalog.stars import utc_time

    t = utc_time(epoch)
    with warnings.catch_warnings():  # utc_time has said it once
        warnings.simplefilter("ignore", ErfaWarning)
        t = t + TimeDelta(dt_s, format="sec")
        t.precision = 6
        return t.isot


def _sequence_epochs(epoch: str, t_s: np.ndarray) -> tuple[list[str], np.ndarray]:
    """``epoch_plus(epoch, t)`` for every ``t`` of ``t_s``, and their Julian years (TT).

    Two vectorised astropy Times for the whole sequence instead of three per
    frame; element by element the same arithmetic, so the same labels and
    Julian years (``julian_year_tt`` of each label) as the per-frame calls.
    """
    import warnings

    from astropy.time import Time, TimeDelta
    from erfa import ErfaWarning

    from ..catalog.stars import julian_year_tt, utc_time

    t0 = utc_time(epoch)  # refuses a malformed epoch, warns once of an extrapolated one
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ErfaWarning)
        shifted = t0 + TimeDelta(np.asarray(t_s, dtype=float), format="sec")
        shifted.precision = 6
        labels = [epoch if dt == 0 else str(s) for dt, s in zip(t_s, shifted.isot)]
        jyears = Time(labels, format="isot", scale="utc").tt.jyear
    jyears[np.asarray(t_s) == 0] = julian_year_tt(epoch)
    return labels, np.asarray(jyears, dtype=float)


@dataclass(frozen=True, kw_only=True, eq=False)
class Scene:
    """One exposure's input.

    Parameters
    ----------
    attitude : (3, 3) array
        Mid-exposure attitude (ICRS -> sensor).
    stars : sim.field.FieldStars
        Candidate stars (unit vectors at the epoch).
    exposure_s : float
        Exposure time T (> 0).
    motion : AngularMotion
        Body motion, t from mid-exposure.
    epoch : str
        Mid-exposure instant, ISO-8601 UTC.
    guide_mag_range : (float, float)
        V range of guide stars (truth column GUIDE).
    flux_e_per_s : (n,) array, optional
        Electron rates overriding the photometry of eq (2) (e.g. for tests).
    sensor : Sensor, optional
        The sensor the stars were selected for (set by the constructors below);
        the renderers use it, and refuse a different one (:func:`scene_sensor`).
    """

    attitude: np.ndarray
    stars: FieldStars
    exposure_s: float
    motion: AngularMotion = field(default_factory=AngularMotion)
    epoch: str = DEFAULT_EPOCH
    guide_mag_range: tuple[float, float] = DEFAULT_GUIDE_MAG_RANGE
    flux_e_per_s: np.ndarray | None = None
    sensor: Sensor | None = None

    def __post_init__(self):
        C = np.asarray(self.attitude, dtype=float)
        if C.shape != (3, 3) or not np.allclose(C @ C.T, np.eye(3), atol=1e-9):
            raise StarsmearError("scene attitude must be a 3 x 3 rotation matrix")
        object.__setattr__(self, "attitude", C)
        if not np.isfinite(self.exposure_s) or self.exposure_s <= 0:
            raise StarsmearError(f"exposure must be positive and finite, got {self.exposure_s!r}")
        if self.flux_e_per_s is not None:
            f = np.asarray(self.flux_e_per_s, dtype=float).reshape(-1)
            if f.shape != (len(self.stars),) or not np.all(np.isfinite(f)) or np.any(f < 0):
                raise StarsmearError("flux_e_per_s needs one finite non-negative rate per star")
            object.__setattr__(self, "flux_e_per_s", f)

    @classmethod
    def from_pointing(cls, ra_rad: float, dec_rad: float, roll_rad: float = 0.0, *,
                      sensor: Sensor, exposure_s: float, motion: AngularMotion | None = None,
                      epoch: str | None = None, catalog=None, max_vmag: float | None = None,
                      guide_mag_range=DEFAULT_GUIDE_MAG_RANGE) -> Scene:
        """The catalog stars that can touch the detector for this pointing.

        ``catalog`` defaults to ``catalog.load.load_catalog()`` (Hipparcos-2).
        """
        from .field import stars_in_field

        if catalog is None:
            from ..catalog.load import load_catalog
            catalog = load_catalog()
        motion = motion or AngularMotion()
        epoch = epoch or DEFAULT_EPOCH
        C = attitude_from_radec_roll(ra_rad, dec_rad, roll_rad)
        stars = stars_in_field(catalog, C, sensor, epoch=epoch, motion=motion,
                               exposure_s=span_s(sensor, exposure_s), max_vmag=max_vmag)
        return cls(attitude=C, stars=stars, exposure_s=exposure_s, motion=motion, epoch=epoch,
                   guide_mag_range=guide_mag_range, sensor=sensor)

    @classmethod
    def from_pixels(cls, x_px, y_px, *, sensor: Sensor, exposure_s: float,
                    flux_e_per_s=None, vmag=None, motion: AngularMotion | None = None,
                    attitude: np.ndarray | None = None, epoch: str = DEFAULT_EPOCH,
                    teff_k=None) -> Scene:
        """Synthetic stars placed at mid-exposure pixel positions (x, y).

        Give either ``flux_e_per_s`` (electron rates) or ``vmag``.  ``ids``
        are 1..n; the default attitude points at RA = Dec = 0, roll 0.
        """
        x = np.atleast_1d(np.asarray(x_px, dtype=float))
        y = np.atleast_1d(np.asarray(y_px, dtype=float))
        C = attitude_from_radec_roll(0.0, 0.0, 0.0) if attitude is None else np.asarray(attitude)
        u = unproject(sensor, x, y) @ C  # sensor -> ICRS: u = C^T s
        n = len(x)
        vm = np.full(n, 5.0) if vmag is None else np.broadcast_to(np.asarray(vmag, float), (n,))
        te = np.full(n, 5800.0) if teff_k is None else np.broadcast_to(np.asarray(teff_k), (n,))
        stars = FieldStars(index=np.arange(n), ids=np.arange(1, n + 1), vmag=np.array(vm),
                           b_v=np.full(n, 0.65), teff_k=np.array(te, float), u_icrs=u)
        flux = None if flux_e_per_s is None else np.broadcast_to(
            np.asarray(flux_e_per_s, float), (n,)).copy()
        return cls(attitude=C, stars=stars, exposure_s=exposure_s,
                   motion=motion or AngularMotion(), epoch=epoch, flux_e_per_s=flux, sensor=sensor)


#: The sensor fields that decide which stars a scene holds (its field of view and span):
#: a scene may be rendered with another detector (noise, gain, QE), not another field.
FIELD_OF_VIEW_FIELDS = ("width_px", "height_px", "pixel_pitch_um", "focal_length_mm",
                        "principal_x_px", "principal_y_px", "k1", "k2", "k3", "p1", "p2",
                        "psf_rms_radius_um", "row_readout_us")


def scene_sensor(scene: Scene, sensor: Sensor | None) -> Sensor:
    """The sensor to render ``scene`` with: ``sensor``, else the scene's own.

    A sensor that differs from the scene's in its detector (noise, gain, QE,
    ...) is fine; one with another field of view (:data:`FIELD_OF_VIEW_FIELDS`)
    is refused, as the scene's stars were selected for the other one.

    Raises
    ------
    StarsmearError
        Neither is given, or the fields of view differ.
    """
    if sensor is None:
        if scene.sensor is None:
            raise StarsmearError("no sensor: pass one, or build the scene with a sensor")
        return scene.sensor
    if scene.sensor is not None and sensor is not scene.sensor:
        diff = [f for f in FIELD_OF_VIEW_FIELDS
                if getattr(sensor, f) != getattr(scene.sensor, f)]
        if diff:
            raise StarsmearError("the scene was built for another sensor's field of view "
                                 f"({', '.join(diff)} differ)")
    return sensor


def span_s(sensor: Sensor, exposure_s: float) -> float:
    """Time span a frame's light arrives over (exposure + rolling-shutter read-out)."""
    return exposure_s + (sensor.height_px - 1) * sensor.row_readout_us * 1e-6


_span_s = span_s


def sequence_times(frames: int, interval_s: float) -> np.ndarray:
    """Mid-exposure times (s from frame 0's) of a sequence's frames."""
    return np.arange(frames) * interval_s


def sequence_attitudes(ra_rad: float, dec_rad: float, roll_rad: float, motion, t) -> np.ndarray:
    """Mid-exposure attitudes (n, 3, 3) at times ``t`` of one continuous rotation (frame 0's
    pointing at t = 0); frame k's does not depend on which other frames are asked for."""
    C0 = attitude_from_radec_roll(ra_rad, dec_rad, roll_rad)
    t = np.asarray(t, dtype=float)
    if t.size == 1 and t[0] == 0:
        return C0[None]
    return propagate(C0, motion or AngularMotion(), t)


def scene_sequence(ra_rad: float, dec_rad: float, roll_rad: float = 0.0, *, sensor: Sensor,
                   exposure_s: float, frames: int, interval_s: float,
                   motion: AngularMotion | None = None, epoch: str | None = None,
                   catalog=None, max_vmag: float | None = None, first: int = 0,
                   stop: int | None = None, attitudes: np.ndarray | None = None) -> list[Scene]:
    """Scenes of ``frames`` exposures of one continuous rotation (those of ``first`` to
    ``stop``, default all).

    Frame 0 is centred on the given pointing and epoch; frame k's mid-exposure
    is ``k * interval_s`` later, its attitude propagated along ``motion``
    (:func:`sequence_attitudes`; ``attitudes`` gives those of frames first..stop
    when already computed).  ``motion`` may be a :class:`sim.motion.ProfileMotion`
    (referenced to frame 0's mid-exposure), which must cover every frame's exposure.
    """
    if frames < 1:
        raise StarsmearError(f"`frames` must be at least 1, got {frames}")
    if frames > 1 and (not np.isfinite(interval_s) or interval_s < exposure_s):
        raise StarsmearError("the frame interval must be finite and at least the exposure")
    stop = frames if stop is None else stop
    if not 0 <= first < stop <= frames:
        raise StarsmearError(f"frames {first} to {stop} are not within 0 to {frames}")
    motion = motion or AngularMotion()
    span = span_s(sensor, exposure_s)
    t_all = sequence_times(frames, interval_s)
    if hasattr(motion, "check_covers"):
        motion.check_covers(-span / 2, float(t_all[-1]) + span / 2,
                            what=f"a sequence of {frames} frames")
    if catalog is None:
        from ..catalog.load import load_catalog
        catalog = load_catalog()
    from .field import stars_in_field

    epoch = epoch or DEFAULT_EPOCH
    t = t_all[first:stop]
    Cs = sequence_attitudes(ra_rad, dec_rad, roll_rad, motion, t) if attitudes is None \
        else np.asarray(attitudes, dtype=float)
    labels, jyears = _sequence_epochs(epoch, t)
    out = []
    for k in range(len(t)):
        m = shift_motion(motion, float(t[k]))
        stars = stars_in_field(catalog, Cs[k], sensor, epoch=float(jyears[k]), motion=m,
                               exposure_s=span, max_vmag=max_vmag)
        out.append(Scene(attitude=Cs[k], stars=stars, exposure_s=exposure_s, motion=m,
                         epoch=labels[k], sensor=sensor))
    return out
