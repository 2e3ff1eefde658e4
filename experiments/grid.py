"""Experiment grids: the one schema of the paper-table TOML files and of ``sweep``.

A grid is the Cartesian product of angular rates x exposures x rate
directions (x extra sensor or tracking settings), each condition simulated
as one continuous turntable-like rotation of ``frames`` frames, every method
run on the same frames.  TOML keys (all optional but ``rates_deg_s``,
``exposures_ms`` and ``methods``):

.. code-block:: toml

    table = 2                    # paper table number (reproduce only)
    sweep = "rate"               # which axis the paper's table varies
    methods = ["simple"]
    rates_deg_s = [1, 2, 3]      # composite rate |omega|
    exposures_ms = [86]
    rate_axis_deg = [30]         # rate direction in the sensor x-y plane, from +x to +y
    frames = 100
    frame_interval_ms = 100      # 10 Hz
    seed = 0
    windows = "predicted"        # or "truth"
    window_px = 0                # 0: the default policy of extract.tracking
    max_tracked = 0              # 0: every guide star in the field
    guide_mag_max = 6.38
    model_scale_error_ppm = 0    # plate-scale error of the camera model used in scoring
    motion = "slew.toml"         # a maneuver file (sim.motion), added to every rate
    loop = ""                    # "gyro", "gyro_free" or "gyro_fail": the tracking loop over
    sequence_frames = 100        #   sequences of full frames (experiments.loop_runner)
    gyro_fail_frame = -1         #   first frame without the gyro (-1: half the sequence)
    [sensor]                     # any Sensor field
    read_noise_e = 30
    [tracking]                   # any field of extract.tracking's error model and budget
    [atmosphere]                 # a ground test: pointing and air (experiments.twin)
    [vary]                       # extra axes (a product with the others): any sensor or
    read_noise_e = [10, 20, 30]  # tracking field, or max_tracked, window_px, guide_mag_max,
    max_tracked = [8, 16]        # model_scale_error_ppm, frame_interval_ms

A condition's extra-axis values are in :attr:`Condition.params` and its key
(which seeds its frames); :meth:`Grid.for_condition` is the grid they make.
A grid without ``vary`` has the same conditions, keys and seeds as before.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import itertools
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..core import validate
from ..core.conventions import DEFAULT_GUIDE_MAG_RANGE
from ..core.errors import StarsmearError

__all__ = ["Grid", "Condition", "load_grid", "condition_seed"]

_LIST_KEYS = ("rates_deg_s", "exposures_ms", "rate_axis_deg", "methods")


@dataclass(frozen=True, kw_only=True)
class Condition:
    """One cell of a grid."""

    rate_deg_s: float
    exposure_ms: float
    rate_axis_deg: float
    #: values of the grid's extra axes (``vary``), as (name, value) pairs
    params: tuple[tuple[str, object], ...] = ()

    @property
    def key(self) -> str:
        """The condition's name; it seeds its frames (extra axes only add to it)."""
        base = f"rate={self.rate_deg_s:g},exp={self.exposure_ms:g},axis={self.rate_axis_deg:g}"
        return base + "".join(f",{n}={v!r}" for n, v in self.params)

    def omega_rad_s(self) -> np.ndarray:
        """Body rate vector: |omega| about an axis in the sensor x-y plane."""
        a = math.radians(self.rate_axis_deg)
        return math.radians(self.rate_deg_s) * np.array([math.cos(a), math.sin(a), 0.0])


@dataclass(frozen=True, kw_only=True)
class Grid:
    """A grid of conditions and what to run on them (see the module docstring)."""

    rates_deg_s: tuple[float, ...]
    exposures_ms: tuple[float, ...]
    methods: tuple[str, ...]
    rate_axis_deg: tuple[float, ...] = (30.0,)
    frames: int = 100
    frame_interval_ms: float = 100.0
    seed: int = 0
    windows: str = "predicted"
    window_px: int = 0
    max_tracked: int = 0
    guide_mag_max: float = DEFAULT_GUIDE_MAG_RANGE[1]
    sensor: dict = field(default_factory=dict)
    tracking: dict = field(default_factory=dict)
    model_scale_error_ppm: float = 0.0
    atmosphere: dict = field(default_factory=dict)
    vary: dict = field(default_factory=dict)
    #: a maneuver file (sim.motion), added to every condition's rate; its text is kept in
    #: ``motion_text`` (what the workers read, and what the fingerprint hashes)
    motion: str = ""
    motion_text: str = ""
    table: int | None = None
    sweep: str | None = None
    paper_exposures_ms: tuple[float, ...] = ()
    loop: str = ""
    sequence_frames: int = 100
    gyro_fail_frame: int = -1

    def __post_init__(self) -> None:
        for name in _LIST_KEYS:
            v = getattr(self, name)
            if isinstance(v, str | int | float):
                v = (v,)
            v = tuple(v)
            if not v:
                raise StarsmearError(f"grid: {name} is empty")
            if len(set(v)) != len(v):
                raise StarsmearError(f"grid: {name} has repeated values {list(v)}")
            object.__setattr__(self, name, v)
        for name in ("rates_deg_s", "exposures_ms", "rate_axis_deg"):
            for x in getattr(self, name):
                if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
                    raise StarsmearError(f"grid: {name} values must be finite numbers, got {x!r}")
        self._check_scalars()
        if any(r < 0 for r in self.rates_deg_s):
            raise StarsmearError("grid: rates must not be negative")
        if any(e <= 0 for e in self.exposures_ms):
            raise StarsmearError("grid: exposures must be positive")
        if max(self.rates_deg_s) > validate.MAX_RATE_DEG_S:
            raise StarsmearError(f"grid: rates must be at most {validate.MAX_RATE_DEG_S:g} deg/s")
        if max(self.exposures_ms) > self.frame_interval_ms:
            raise StarsmearError(
                f"grid: exposure {max(self.exposures_ms):g} ms is longer than the frame "
                f"interval {self.frame_interval_ms:g} ms")
        if self.windows not in ("predicted", "truth"):
            raise StarsmearError(f"grid: windows must be 'predicted' or 'truth', got {self.windows!r}")
        object.__setattr__(self, "paper_exposures_ms", tuple(self.paper_exposures_ms))
        if self.paper_exposures_ms and len(self.paper_exposures_ms) != len(self.exposures_ms):
            raise StarsmearError("grid: paper_exposures_ms must match exposures_ms")
        from ..extract.registry import METHODS

        # "lost_in_space": the frame solved from its pixels alone (experiments.runner)
        unknown = [m for m in self.methods if m not in METHODS and m != "lost_in_space"]
        if unknown:
            raise StarsmearError(f"grid: unknown method(s) {unknown}; known: {sorted(METHODS)}")
        for name in ("sensor", "tracking"):
            if not isinstance(getattr(self, name), dict):
                raise StarsmearError(f"grid: {name} must be a table, got {getattr(self, name)!r}")
        from ..sim.sensor import Sensor

        Sensor.from_mapping(self.sensor)  # validate now, with a clear message
        from .twin import check_atmosphere

        object.__setattr__(self, "atmosphere", check_atmosphere(self.atmosphere))
        self._check_vary()
        self._check_motion()
        if not self.vary:
            self.tracking_config()  # [tracking] too (with extra axes: per combination)
        # the work of a frame grows with the square of the smear (core.validate.MAX_SMEAR_PX)
        f_px = max(self.for_condition(c).make_sensor().focal_length_px
                   for c in self._axis_conditions())
        fastest = math.radians(max(self.rates_deg_s)) + self._motion_max_rate()
        smear = fastest * max(self.exposures_ms) * 1e-3 * f_px
        if smear > validate.MAX_SMEAR_PX:
            raise StarsmearError(
                f"grid: {math.degrees(fastest):g} deg/s for {max(self.exposures_ms):g} ms smears "
                f"a star over {smear:.0f} px, more than the {validate.MAX_SMEAR_PX:.0f} px a "
                "frame may take (its work grows with the square of the smear)")

    def _check_scalars(self) -> None:
        """Type and range of every single-valued key (a TOML file can hold anything)."""
        def num(name, **kw):  # checked, kept as given (the fingerprint hashes it)
            validate.number(f"grid: {name}", getattr(self, name), **kw)

        def whole(name, **kw):
            object.__setattr__(self, name, validate.whole(f"grid: {name}", getattr(self, name),
                                                          **kw))

        num("frame_interval_ms", positive=True, maximum=validate.MAX_INTERVAL_MS)
        num("guide_mag_max")
        num("model_scale_error_ppm")
        whole("frames", minimum=1, maximum=validate.MAX_FRAMES)
        object.__setattr__(self, "seed", validate.seed("grid: seed", self.seed))
        whole("window_px", minimum=0)
        whole("max_tracked", minimum=0)
        whole("sequence_frames", minimum=2, maximum=validate.MAX_FRAMES)
        whole("gyro_fail_frame", minimum=-1)
        modes = ("", "gyro", "gyro_free", "gyro_fail")  # pipeline.loop.LOOP_MODES
        if self.loop not in modes:
            raise StarsmearError(f"grid: loop must be one of {', '.join(repr(m) for m in modes)}, "
                                 f"got {self.loop!r}")
        if self.table is not None:
            whole("table")

    def _check_vary(self) -> None:
        """``vary``: extra axes over any sensor field, tracking field or grid-level tracking
        setting; each value is validated by building what it sets."""
        if not isinstance(self.vary, dict):
            raise StarsmearError(f"grid: vary must be a table of NAME = [values], got {self.vary!r}")
        known = vary_names()
        out = {}
        for name, values in self.vary.items():
            if name not in known:
                close = difflib.get_close_matches(str(name), sorted(known), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise StarsmearError(f"grid: vary: unknown parameter {name!r}{hint}; a sensor or "
                                     "tracking field, or " + ", ".join(GRID_AXES))
            vals = list(values) if isinstance(values, list | tuple) else [values]
            if not vals:
                raise StarsmearError(f"grid: vary: {name} has no values")
            if len({repr(v) for v in vals}) != len(vals):
                raise StarsmearError(f"grid: vary: {name} has repeated values {vals}")
            out[str(name)] = vals
        object.__setattr__(self, "vary", out)
        for c in self._axis_conditions() if out else ():
            try:
                self.for_condition(c)  # validates the sensor and tracking it makes
            except StarsmearError as exc:
                where = ", ".join(f"{n} = {v!r}" for n, v in c.params)
                msg = str(exc).replace("grid: ", "").replace("grid [tracking]: ", "")
                raise StarsmearError(f"grid: vary ({where}): {msg}") from None

    def _check_motion(self) -> None:
        """``motion``: read the file once (its text travels with the grid), and check that it
        covers every condition's frames."""
        if not isinstance(self.motion, str) or not isinstance(self.motion_text, str):
            raise StarsmearError("grid: motion must be the name of a motion file (.csv or .toml)")
        if not self.motion:
            if self.motion_text:
                raise StarsmearError("grid: motion_text without motion")
            return
        if not self.motion_text:
            try:
                data = Path(self.motion).read_bytes()
            except FileNotFoundError:
                raise StarsmearError(f"grid: motion file not found: {self.motion}") from None
            except OSError as exc:
                raise StarsmearError(f"grid: cannot read motion file {self.motion}: "
                                     f"{exc.strerror}") from None
            try:
                object.__setattr__(self, "motion_text", data.decode("utf-8"))
            except UnicodeDecodeError:
                raise StarsmearError(f"grid: motion file {self.motion} is not UTF-8 text") from None
        from ..sim.scene import span_s

        for c in self._axis_conditions():
            sensor = self.for_condition(c).make_sensor()
            m = self.frame_motion(c, sensor)
            span = span_s(sensor, max(self.exposures_ms) * 1e-3)
            interval = self.for_condition(c).frame_interval_ms * 1e-3
            m.check_covers(-span / 2, (self.frames - 1) * interval + span / 2,
                           what=f"a condition of {self.frames} frames")

    def motion_profile(self):
        """The profile of ``motion`` (:class:`sim.motion.MotionProfile`), or None."""
        if not self.motion:
            return None
        from ..sim.motion import parse_motion

        return parse_motion(self.motion_text.encode("utf-8"), self.motion)

    def frame_motion(self, cond: Condition, sensor, exposure_ms: float | None = None):
        """Frame 0's motion of ``cond``: its constant rate, plus the maneuver file's profile."""
        from ..sim.attitude import AngularMotion

        prof = self.motion_profile()
        if prof is None:
            return AngularMotion.constant(cond.omega_rad_s())
        from ..sim.motion import sequence_motion

        exp = cond.exposure_ms if exposure_ms is None else exposure_ms
        return sequence_motion(prof, sensor, exp * 1e-3, cond.omega_rad_s())

    def _motion_max_rate(self) -> float:
        prof = self.motion_profile()
        if prof is None:
            return 0.0
        from ..sim.motion import ProfileMotion

        return ProfileMotion(prof, 0.0).max_rate_rad_s(0.0, prof.t_end)

    def _axis_conditions(self) -> list[Condition]:
        """One condition per combination of the extra axes (rate, exposure, axis first)."""
        return [Condition(rate_deg_s=float(self.rates_deg_s[0]),
                          exposure_ms=float(self.exposures_ms[0]),
                          rate_axis_deg=float(self.rate_axis_deg[0]), params=p)
                for p in self._param_combinations()]

    def _param_combinations(self) -> list[tuple[tuple[str, object], ...]]:
        names = list(self.vary)
        return [tuple(zip(names, vals)) for vals in itertools.product(*self.vary.values())]

    def conditions(self) -> list[Condition]:
        return [Condition(rate_deg_s=float(r), exposure_ms=float(e), rate_axis_deg=float(a),
                          params=p)
                for r, e, a, p in itertools.product(self.rates_deg_s, self.exposures_ms,
                                                    self.rate_axis_deg,
                                                    self._param_combinations())]

    def tracking_config(self):
        """The tracker's :class:`~starsmear.extract.tracking.TrackingConfig` of this grid."""
        from ..extract.tracking import TrackingConfig

        kw = dict(self.tracking)
        if self.window_px:
            kw["window_px"] = self.window_px
        try:
            return TrackingConfig(**kw)
        except (TypeError, ValueError) as exc:
            raise StarsmearError(f"grid [tracking]: {exc}") from None

    def for_condition(self, cond: Condition) -> Grid:
        """This grid with ``cond``'s extra-axis values applied (and no extra axes left)."""
        if not cond.params:
            return self if not self.vary else dataclasses.replace(self, vary={})
        sensor, tracking, top = dict(self.sensor), dict(self.tracking), {}
        for name, value in cond.params:
            if name in GRID_AXES:
                top[name] = value
            elif name in _sensor_names():
                sensor[name] = value
            else:
                tracking[name] = value
        return dataclasses.replace(self, sensor=sensor, tracking=tracking, vary={}, **top)

    def make_sensor(self):
        from ..sim.sensor import Sensor

        return Sensor.from_mapping(self.sensor)

    def fingerprint(self) -> str:
        """A digest of everything that changes the results (for resume checks)."""
        d = asdict(self)
        for meta in ("table", "sweep", "paper_exposures_ms"):
            d.pop(meta, None)
        if not self.motion:  # a grid without a maneuver keeps its fingerprint
            d.pop("motion", None)
            d.pop("motion_text", None)
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]

    @classmethod
    def from_mapping(cls, data: dict, *, source: str = "grid") -> Grid:
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(data) - known)
        if unknown:
            raise StarsmearError(f"{source}: unknown key(s) {unknown}")
        missing = [k for k in ("rates_deg_s", "exposures_ms", "methods") if k not in data]
        if missing:
            raise StarsmearError(f"{source}: missing key(s) {missing}")
        try:
            return cls(**data)
        except StarsmearError as exc:
            raise StarsmearError(f"{source}: {exc}".replace(f"{source}: grid: ", f"{source}: ")) from None
        except TypeError as exc:
            raise StarsmearError(f"{source}: {exc}") from None


#: grid-level settings that ``vary`` may take as axes (the window budget among them)
GRID_AXES = ("max_tracked", "window_px", "guide_mag_max", "model_scale_error_ppm",
             "frame_interval_ms")


def _sensor_names() -> tuple[str, ...]:
    from ..sim.sensor import Sensor

    return tuple(Sensor.field_names())


def vary_names() -> set[str]:
    """Every parameter ``vary`` takes: Sensor fields, TrackingConfig fields, :data:`GRID_AXES`."""
    from ..extract.tracking import TrackingConfig

    tracking = {f.name for f in dataclasses.fields(TrackingConfig) if f.init}
    return set(_sensor_names()) | tracking | set(GRID_AXES)


def load_grid(path: str | Path, **overrides) -> Grid:
    """Read a grid TOML file; ``overrides`` (not None) replace its keys."""
    from ..core.tomlfile import read_toml

    data = read_toml(path, kind="grid")
    if isinstance(data.get("motion"), str) and data["motion"]:  # relative to the grid file
        data["motion"] = str(Path(path).parent / data["motion"])
    data.update({k: v for k, v in overrides.items() if v is not None})
    return Grid.from_mapping(data, source=str(path))


def condition_seed(seed: int, *parts) -> np.random.SeedSequence:
    """A seed sequence derived from the grid seed and a task key (order-free, worker-free)."""
    digest = hashlib.sha256(json.dumps([str(p) for p in parts]).encode()).digest()
    words = [int.from_bytes(digest[i:i + 4], "little") for i in range(0, 16, 4)]
    return np.random.SeedSequence([int(seed), *words])
