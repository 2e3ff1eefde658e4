"""Warm start of the local sweep workers (imported by the forkserver, not by users).

A local ``starsmear sweep`` (or ``render --frames --workers``) starts its Dask workers from a multiprocessing
*forkserver* that imports this module once.  Importing it loads what every
task needs — Dask's worker code, the simulator and the extractors, the
catalog — and runs one small frame through every extraction method, so the
compiled kernels are loaded and the lazy imports done.  Each worker is then a
``fork`` of this warm process: it starts in a few milliseconds with nothing
left to load, instead of a fresh interpreter paying ~1 s of imports and first
calls before its first task.  The forkserver is started at the beginning of
:func:`experiments.sweep.run_sweep`, so this work overlaps the main
process's own start-up (measured by ``starsmear bench --sections sweep``).

The forkserver process is single-threaded when it forks, so the workers are
safe ``fork`` children.  A failure here only costs speed: the workers import
what they need when their first task runs.
"""

from __future__ import annotations

import logging
import os
from dataclasses import asdict

log = logging.getLogger(__name__)


def warm_up(what: str = "all") -> bool:
    """Import the workers' modules and run one 1-frame task of every method (``what`` =
    "all"), or only the whole-frame renderer's path (``what`` = "render": the workers of
    ``render --frames``, which never extract)."""
    try:
        import distributed  # noqa: F401  (what a worker process imports first)

        if what == "render":
            _warm_render()
            return True
        from ..extract.registry import METHODS
        from .grid import Grid
        from .runner import run_chunk

        # with the field test's atmosphere: astropy's ICRS -> AltAz of the paper's night is
        # computed once here (sim.atmosphere caches it) instead of once per worker
        grid = Grid(rates_deg_s=(3.0,), exposures_ms=(50.0,), methods=tuple(METHODS), frames=1,
                    atmosphere={"elevation_deg": 30.0})
        run_chunk(asdict(grid), 0, 0, 1)
        _warm_render()
    except Exception as exc:  # pragma: no cover - only speed is lost
        log.debug("worker warm-up failed: %s", exc)
        return False
    return True


def _warm_render() -> None:
    """The whole-frame path of ``render --frames`` workers: the catalog and its KD-tree,
    one small smeared frame and its FITS bytes (to the null device)."""
    import numpy as np

    from ..catalog.load import load_catalog
    from ..sim.attitude import AngularMotion
    from ..sim.fitsio import write_fits
    from ..sim.render import render
    from ..sim.scene import scene_sequence
    from ..sim.sensor import Sensor

    sensor = Sensor()
    scene = scene_sequence(1.0, 0.5, sensor=sensor, exposure_s=0.05, frames=1, interval_s=0.05,
                           motion=AngularMotion.constant(np.radians([3.0, 0.0, 0.0])),
                           catalog=load_catalog(), max_vmag=4.0)[0]
    write_fits(render(scene, sensor, rng=0), os.devnull)


WARM = warm_up(os.environ.get("STARSMEAR_WARM", "all"))
