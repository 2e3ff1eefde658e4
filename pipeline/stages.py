"""The stages of a frame's life and the pipeline that composes them.

A stage is a small object with a ``name``, the :class:`~starsmear.pipeline.frame.FrameData`
fields it ``needs`` and those it ``gives``, and ``run(data) -> data``.  A
:class:`Pipeline` is an ordered tuple of stages; it checks when it is built that
every stage's needs are given by the caller or by a stage before it.  New
stages (blind detection, identification, attitude, rate) are a class here or in
their own module plus one :func:`register_stage` line, and every user -- the
sweeps, the reproduction, ``starsmear extract``, the benchmarks -- composes
the same stages::

    from . import stages as st
    pipe = st.Pipeline([st.GuideSelection(), st.Track(), st.RenderWindows(),
                        st.Extract(["simple"]), st.Score()])
    out = pipe.run(FrameData(sensor=sensor, rng=rng, scene=scene))
    out.scores[0].err_arcsec

Randomness: the stages that draw (``track``: the attitude and gyro errors;
``render``/``render_windows``: the noise) take from ``data.rng`` in pipeline
order, so a composition gives the same bytes for the same seed.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np

from ..core.errors import StarsmearError
from ..core.units import radec_to_unit
from ..extract.context import FrameContext
from ..extract.registry import get_method
from ..extract.tracking import TrackingConfig, cut_windows, plan_windows
from ..sim.camera import project
from ..sim.frame import empty_truth
from ..sim.render import render, star_truth
from ..sim.sensor import Sensor
from ..sim.windows import render_windows
from .frame import Extraction, FrameData, GuideStars, Windows
from .scoring import score_frame

__all__ = ["Stage", "Pipeline", "STAGES", "register_stage", "GuideSelection", "GuideFromTruth",
           "Track", "RenderFrame", "RenderWindows", "CutWindows", "Extract", "Score",
           "truth_rows"]

#: the fields a caller may fill before the first stage
INPUT_FIELDS = ("sensor", "rng", "index", "frame_interval_s", "scene", "frame")


@runtime_checkable
class Stage(Protocol):
    """One step of a frame's life: reads ``needs``, fills ``gives``."""

    name: ClassVar[str]
    needs: ClassVar[tuple[str, ...]]
    gives: ClassVar[tuple[str, ...]]

    def run(self, data: FrameData) -> FrameData:
        ...


class Pipeline:
    """An ordered composition of stages, checked when it is built.

    Parameters
    ----------
    stages : sequence of Stage
    given : fields the caller fills (default: the scene or the frame, the sensor and rng)
    """

    def __init__(self, stages: Sequence[Stage], *, given: Sequence[str] = INPUT_FIELDS):
        self.stages = tuple(stages)
        have = set(given)
        for s in self.stages:
            missing = [n for n in s.needs if n not in have]
            if missing:
                raise StarsmearError(f"pipeline: stage {s.name!r} needs {', '.join(missing)}, "
                                     "which no earlier stage gives")
            have.update(s.gives)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.stages)

    def run(self, data: FrameData) -> FrameData:
        """Run every stage on ``data``; returns the filled copy."""
        for s in self.stages:
            data = s.run(data)
        return data

    def __repr__(self) -> str:
        return f"Pipeline({' -> '.join(self.names)})"


def _need(data: FrameData, name: str):
    value = getattr(data, name)
    if value is None:
        raise StarsmearError(f"pipeline: this frame has no {name}")
    return value


class GuideSelection:
    """The guide stars of a simulated frame: the scene's stars with V in the guide
    range whose mid-exposure position is on the detector, brightest first, the
    ``max_tracked`` brightest (0: all).  ``mag_range`` None takes the scene's."""

    name = "guide"
    needs = ("scene",)
    gives = ("guide",)

    def __init__(self, *, max_tracked: int = 0, mag_range: tuple[float, float] | None = None):
        self.max_tracked = int(max_tracked)
        self.mag_range = mag_range

    def run(self, data: FrameData) -> FrameData:
        scene, sensor = _need(data, "scene"), data.sensor
        stars = scene.stars
        lo, hi = self.mag_range or scene.guide_mag_range
        x, y = project(sensor, stars.u_icrs @ scene.attitude.T)
        sel = np.flatnonzero((stars.vmag >= lo) & (stars.vmag <= hi)
                             & (x >= -0.5) & (x < sensor.width_px - 0.5)
                             & (y >= -0.5) & (y < sensor.height_px - 0.5))
        sel = sel[np.argsort(stars.vmag[sel], kind="stable")]
        if self.max_tracked:
            sel = sel[:self.max_tracked]
        guide = GuideStars(ids=np.asarray(stars.ids[sel], dtype=np.int64),
                           u_icrs=stars.u_icrs[sel], vmag=stars.vmag[sel], rows=sel)
        return dataclasses.replace(data, guide=guide)


class GuideFromTruth:
    """The guide stars of a frame read from disk: its TRUTH rows with GUIDE = 1, in order."""

    name = "guide_from_truth"
    needs = ("frame",)
    gives = ("guide",)

    def run(self, data: FrameData) -> FrameData:
        g = _need(data, "frame").guide
        u = radec_to_unit(np.radians(g["RA_DEG"]), np.radians(g["DEC_DEG"]))
        guide = GuideStars(ids=np.asarray(g["HIP"], dtype=np.int64), u_icrs=u,
                           vmag=np.asarray(g["VMAG"], dtype=float))
        return dataclasses.replace(data, guide=guide)


class Track:
    """Open the tracking windows from the previous attitude and the gyro
    (:func:`extract.tracking.plan_windows`); ``mode="truth"`` centres them on the truth."""

    name = "track"
    needs = ("guide",)
    gives = ("plan",)

    def __init__(self, config: TrackingConfig | None = None, *, mode: str = "predicted"):
        self.config = TrackingConfig() if config is None else config
        self.mode = mode

    def run(self, data: FrameData) -> FrameData:
        guide = _need(data, "guide")
        plan = plan_windows(data.attitude, guide.u_icrs, data.sensor, omega_rad_s=data.rate_rad_s,
                            exposure_s=data.exposure_s, frame_interval_s=data.frame_interval_s,
                            config=self.config, mode=self.mode, rng=data.rng)
        return dataclasses.replace(data, plan=plan)


class RenderFrame:
    """Render the whole frame (:func:`sim.render.render`)."""

    name = "render"
    needs = ("scene",)
    gives = ("frame",)

    def __init__(self, **options):
        self.options = options

    def run(self, data: FrameData) -> FrameData:
        frame = render(_need(data, "scene"), data.sensor, rng=data.rng, **self.options)
        return dataclasses.replace(data, frame=frame)


def truth_rows(truth: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Rows of ``truth`` for the catalog ``ids`` (HIP), in that order.

    An id without a row (its spot touches none of the rendered pixels) gets a
    row with that id and NaN positions.
    """
    out = empty_truth(len(ids))
    out["HIP"] = ids
    for name in ("X", "Y", "X_START", "Y_START", "X_END", "Y_END"):
        out[name] = np.nan
    if len(truth) and len(ids):
        order = np.argsort(truth["HIP"], kind="stable")
        pos = np.searchsorted(truth["HIP"][order], ids)
        pos = np.minimum(pos, len(truth) - 1)
        hit = truth["HIP"][order[pos]] == ids
        out[hit] = truth[order[pos[hit]]]
    return out


def _context(data: FrameData, plan) -> FrameContext:
    return FrameContext(sensor=data.sensor, exposure_s=data.exposure_s, blur_px=plan.blur_px,
                        omega_rad_s=plan.omega_gyro_rad_s)


class RenderWindows:
    """Render only the tracking windows (:func:`sim.windows.render_windows`:
    statistically a crop of the full frame); their truth is the renderer's
    (:func:`sim.render.star_truth` of the windows' guide stars: the rows the full frame's
    TRUTH table would hold, without drawing every star that touches a window again)."""

    name = "render_windows"
    needs = ("scene", "plan", "guide")
    gives = ("windows",)

    def run(self, data: FrameData) -> FrameData:
        plan, guide = _need(data, "plan"), _need(data, "guide")
        N = plan.window_px
        centres = plan.origins + (N - 1) / 2.0  # puts each window exactly on the tracker's origin
        stack = render_windows(_need(data, "scene"), data.sensor, centres, N, rng=data.rng)
        if len(stack.index) != len(plan.origins):  # both drop windows off the detector
            raise RuntimeError("renderer and tracker disagree on the windows")
        scene = data.scene
        if guide.rows is None:  # guide stars from elsewhere: the stack's own truth table
            truth = truth_rows(stack.truth, guide.ids[plan.star_index])
        else:
            truth = star_truth(scene, data.sensor, guide.rows[plan.star_index])
        win = Windows(pixels=stack.pixels, origins=stack.origins_xy, star_index=plan.star_index,
                      truth=truth, ctx=_context(data, plan))
        return dataclasses.replace(data, windows=win)


class CutWindows:
    """Cut the tracking windows out of a full frame; their truth is the frame's TRUTH."""

    name = "cut_windows"
    needs = ("frame", "plan", "guide")
    gives = ("windows",)

    def run(self, data: FrameData) -> FrameData:
        frame, plan, guide = _need(data, "frame"), _need(data, "plan"), _need(data, "guide")
        if frame.ideal:
            raise StarsmearError("this is an ideal frame (expected electrons); the extractors "
                                 "work on quantised frames")
        pixels = cut_windows(frame.pixels, plan.origins, plan.window_px)
        win = Windows(pixels=pixels, origins=plan.origins, star_index=plan.star_index,
                      truth=truth_rows(frame.truth, guide.ids[plan.star_index]),
                      ctx=_context(data, plan))
        return dataclasses.replace(data, windows=win)


class Extract:
    """Run extractors (by registry name) on the same windows, each timed."""

    name = "extract"
    needs = ("windows",)
    gives = ("extractions",)

    def __init__(self, methods: Sequence[str]):
        self.methods = tuple((m, get_method(m)) for m in methods)

    def run(self, data: FrameData) -> FrameData:
        w = _need(data, "windows")
        out = []
        for name, method in self.methods:
            t0 = time.perf_counter()
            det = method.extract(w.pixels, w.origins, w.ctx)
            out.append(Extraction(method=name, detections=det, time_s=time.perf_counter() - t0))
        return dataclasses.replace(data, extractions=tuple(out))


class Score:
    """Score every extraction against the windows' truth (:mod:`pipeline.scoring`).

    ``camera`` is the camera model that turns centroids into vectors (default:
    the frame's sensor; a different one models a calibration residual).
    """

    name = "score"
    needs = ("windows", "guide", "extractions")
    gives = ("scores",)

    def __init__(self, *, camera: Sensor | None = None, correct_px: float = 2.0):
        self.camera = camera
        self.correct_px = correct_px

    def run(self, data: FrameData) -> FrameData:
        w, guide = _need(data, "windows"), _need(data, "guide")
        u = guide.u_icrs[w.star_index]
        # the denominator: the guide stars in the field, or the tracker's share of them
        n_guide = data.plan.n_assigned if data.plan is not None else len(guide)
        n_guide = max(n_guide, len(w))
        scores = tuple(
            score_frame(e.detections, truth=w.truth, u_catalog=u, C_true=data.attitude,
                        sensor=data.sensor, camera_sensor=self.camera, correct_px=self.correct_px,
                        method=e.method, time_s=e.time_s, window_px=w.window_px,
                        n_guide=n_guide)
            for e in data.extractions)
        return dataclasses.replace(data, scores=scores)


#: stage name -> class; a new stage is one more entry (or a call of :func:`register_stage`)
STAGES: dict[str, type] = {cls.name: cls for cls in (
    GuideSelection, GuideFromTruth, Track, RenderFrame, RenderWindows, CutWindows, Extract,
    Score)}


def register_stage(cls: type) -> type:
    """Register a stage class under its ``name`` (usable as a decorator)."""
    for attr in ("name", "needs", "gives", "run"):
        if not hasattr(cls, attr):
            raise StarsmearError(f"stage {cls!r} has no {attr!r}")
    if cls.name in STAGES:
        raise StarsmearError(f"stage {cls.name!r} is already registered")
    STAGES[cls.name] = cls
    return cls
