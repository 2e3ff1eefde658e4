"""The ground test's stage: the scene seen through the air (:mod:`sim.atmosphere`).

``atmosphere`` replaces the scene's star directions by their apparent (refracted)
ones and sets each star's electron rate to the photometry of eq (2) times the
extinction and a fresh scintillation draw.  It runs after ``guide`` and ``track``
(the guide stars and the tracker's predictions keep the catalog directions, as a
tracker's catalog does) and before the rendering (which then draws, and its truth
holds, the apparent positions).  Its randomness is a child stream of the frame's
(``rng.spawn``), so switching it on or off leaves every other draw of the frame as
it was.  Cost: 0.8 ms per frame for the ~1000 stars of a frame's scene, against 3.5 ms for
rendering its 13 windows (median of 40 frames, 3.1 deg/s, 50 ms, measured side by side).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..core.errors import StarsmearError
from ..sim.atmosphere import Atmosphere
from ..sim.photometry import electron_rate
from .frame import FrameData
from .stages import register_stage

__all__ = ["AtmosphereStage"]


@register_stage
class AtmosphereStage:
    """Refraction, extinction and scintillation of the scene's stars (see the module
    docstring); ``t0_s`` is the atmosphere's epoch minus the first frame's, so that frame
    k is at ``t0_s + k * frame_interval_s``."""

    name = "atmosphere"
    needs = ("scene",)
    gives = ("scene",)

    def __init__(self, atmosphere: Atmosphere, *, t0_s: float = 0.0):
        self.atmosphere = atmosphere
        self.t0_s = float(t0_s)

    def run(self, data: FrameData) -> FrameData:
        scene = data.scene
        if scene is None:
            raise StarsmearError("pipeline: the atmosphere needs a simulated scene")
        t = self.t0_s + data.index * data.frame_interval_s
        stars = scene.stars
        atm = self.atmosphere
        rates = (np.asarray(scene.flux_e_per_s, dtype=float) if scene.flux_e_per_s is not None
                 else np.asarray(electron_rate(data.sensor, stars.vmag, stars.teff_k), float))
        rng = data.rng.spawn(1)[0]
        f = atm.flux_factor(stars.u_icrs, aperture_mm=data.sensor.aperture_diameter_mm,
                            exposure_s=scene.exposure_s, rng=rng, t_s=t)
        seen = dataclasses.replace(stars, u_icrs=atm.apparent(stars.u_icrs, t))
        return dataclasses.replace(data, scene=dataclasses.replace(scene, stars=seen,
                                                                   flux_e_per_s=rates * f))
