"""starsmear: an end-to-end star-sensor simulator for high-dynamic conditions.

A real catalog is projected through a star-tracker camera, every star is
rendered as the spot or streak a turning sensor records (with noise and
quantisation and exact truth), extractors run in tracking windows, and the
results are scored on eq (15) and the extraction rate.

The public API is importable from here; the names load lazily, so ``import
starsmear`` itself costs nothing (the CLI and the Dask workers import only
what they use)::

    import starsmear as ss
    scene = ss.Scene.from_pointing(...)

Layers, bottom up (a test forbids imports that run down-up): ``core`` (errors,
units, conventions, files) < ``catalog`` < ``sim`` (geometry, sensor, scene,
the physics model, renderer, FITS) < ``extract`` (extractors, tracking,
attitude) < ``pipeline`` (stages, scoring) < ``experiments`` (grids, sweeps,
the reproduction, benchmarks) < ``cli``.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: public name -> module that defines it
_API = {
    # errors, units, conventions
    "StarsmearError": "starsmear.core.errors",
    "RAD_TO_ARCSEC": "starsmear.core.units",
    "radec_to_unit": "starsmear.core.units",
    "unit_to_radec": "starsmear.core.units",
    "DEFAULT_EPOCH": "starsmear.core.conventions",
    "DEFAULT_GUIDE_MAG_RANGE": "starsmear.core.conventions",
    # catalogs
    "load_catalog": "starsmear.catalog.load",
    "load_hipparcos": "starsmear.catalog.hipparcos",
    "read_user_catalog": "starsmear.catalog.user",
    "StarTable": "starsmear.catalog.stars",
    # sensor, geometry, motion, scene
    "Sensor": "starsmear.sim.sensor",
    "AngularMotion": "starsmear.sim.attitude",
    "attitude_from_radec_roll": "starsmear.sim.attitude",
    "radec_roll_from_attitude": "starsmear.sim.attitude",
    "propagate": "starsmear.sim.attitude",
    "project": "starsmear.sim.camera",
    "unproject": "starsmear.sim.camera",
    "Scene": "starsmear.sim.scene",
    "scene_sequence": "starsmear.sim.scene",
    # rendering and frames
    "render": "starsmear.sim.render",
    "render_windows": "starsmear.sim.windows",
    "DetectorEffects": "starsmear.sim.noise",
    "Frame": "starsmear.sim.frame",
    "read_frame": "starsmear.sim.fitsio",
    "write_fits": "starsmear.sim.fitsio",
    # extraction
    "METHODS": "starsmear.extract.registry",
    "get_method": "starsmear.extract.registry",
    "register": "starsmear.extract.registry",
    "FrameContext": "starsmear.extract.context",
    "TrackingConfig": "starsmear.extract.tracking",
    "solve_wahba": "starsmear.extract.attitude",
    # the pipeline and scoring
    "FrameData": "starsmear.pipeline.frame",
    "Pipeline": "starsmear.pipeline.stages",
    "STAGES": "starsmear.pipeline.stages",
    "register_stage": "starsmear.pipeline.stages",
    "GuideSelection": "starsmear.pipeline.stages",
    "GuideFromTruth": "starsmear.pipeline.stages",
    "Track": "starsmear.pipeline.stages",
    "RenderFrame": "starsmear.pipeline.stages",
    "RenderWindows": "starsmear.pipeline.stages",
    "CutWindows": "starsmear.pipeline.stages",
    "Extract": "starsmear.pipeline.stages",
    "Score": "starsmear.pipeline.stages",
    "LostInSpace": "starsmear.pipeline.lis",
    "ScoreLis": "starsmear.pipeline.lis",
    "solve_image": "starsmear.extract.lis",
    "FrameScore": "starsmear.pipeline.scoring",
    "METRICS": "starsmear.pipeline.scoring",
    "score_frame": "starsmear.pipeline.scoring",
    "summarise": "starsmear.pipeline.scoring",
    "angular_distance_error": "starsmear.pipeline.scoring",
}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    try:
        module = _API[name]
    except KeyError:
        raise AttributeError(f"module 'starsmear' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
