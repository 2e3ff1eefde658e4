"""Maneuvers from a file: body-rate profiles (segments of constant angular acceleration,
rate time series) plus jitter (sinusoids or a PSD), as the renderer's motion.

A :class:`MotionProfile` is omega(t) over [0, t_end] of *profile time*: ``t = 0`` is the
instant frame 0's light starts (its exposure start, less half the rolling-shutter read-out
when there is one).  omega(t) is piecewise linear (each piece one constant angular
acceleration) plus a sum of sinusoidal angular displacements::

    omega(t) = w0_i + a_i (t - t_i)   (t_i <= t < t_{i+1})
               + sum_j A_j 2 pi f_j cos(2 pi f_j t + phi_j)

:class:`ProfileMotion` is a profile seen from one frame (t from that frame's mid-exposure,
plus an optional constant rate on top): it answers what the renderer asks of a motion
(``omega``, ``rate_rad_s``, ``shifted``, ``sweep_rad``), so the one physics model (the
attitude integrated by :func:`sim.attitude.propagate`, the smear sub-stepped along it)
follows the profile within each exposure.

Files (``--motion FILE``):

* CSV, a rate time series: header ``t_s,wx_deg_s,wy_deg_s,wz_deg_s``, one row per sample;
  the rate is interpolated linearly between samples (constant acceleration between them).
* CSV, an attitude time series: header ``t_s,qw,qx,qy,qz`` (unit quaternions ICRS ->
  sensor, scalar first, as the ``render --frames`` index writes them): the body rate
  between two samples is the constant rate that turns one attitude into the next.  The
  series gives the motion; the pointing of frame 0 is still ``--ra/--dec/--roll``.
* TOML::

      rate_deg_s = [0, 0, 0]       # body rate at t = 0 (with segments)
      [[segment]]                  # constant angular acceleration, one after the other
      duration_s = 0.5             # or t_end_s; t_start_s (optional) must meet the last end
      accel_deg_s2 = [4, 0, 0]
      [series]                     # or a time series, as the CSV
      t_s = [0, 0.1, 0.2]
      rate_deg_s = [[0, 0, 0], [1, 0, 0], [2, 0, 0]]
      [[jitter]]                   # sinusoidal angular displacement, per axis
      amplitude_arcsec = [2, 2, 0]
      freq_hz = 15
      phase_deg = [0, 90, 0]       # optional
      [jitter_psd]                 # one-sided PSD of the angle, arcsec^2/Hz
      freq_hz = [1, 2, 4, 8]
      psd_arcsec2_hz = [4, 2, 1, 0.5]   # a value per frequency (all axes) or [x, y, z] each
      seed = 0                     # the random phases

  A PSD becomes one sinusoid per frequency, amplitude sqrt(2 PSD df) (df: the width of
  the frequency's bin, between the midpoints to its neighbours), phases drawn from ``seed``.

Refused, in one line: times not increasing, a gap between samples (a spacing more than
:data:`GAP_FACTOR` times the median spacing) or between segments, NaN or infinite values,
unknown keys or columns, and (by :meth:`ProfileMotion.check_covers`) a profile shorter
than the sequence it drives.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import StarsmearError

__all__ = ["MotionProfile", "ProfileMotion", "load_motion", "parse_motion", "sequence_motion",
           "GAP_FACTOR", "CSV_COLUMNS", "QUATERNION_COLUMNS"]

#: A spacing between samples this many times the median spacing is a gap (lost telemetry).
GAP_FACTOR = 10.0
CSV_COLUMNS = ("t_s", "wx_deg_s", "wy_deg_s", "wz_deg_s")
#: an attitude series: quaternions ICRS -> sensor, scalar first (the index's q_w ... q_z)
QUATERNION_COLUMNS = ("t_s", "qw", "qx", "qy", "qz")
_TOML_KEYS = {"rate_deg_s", "segment", "series", "jitter", "jitter_psd"}
_ARCSEC = math.pi / (180.0 * 3600.0)


@dataclass(frozen=True, eq=False)
class MotionProfile:
    """omega(t) (rad/s) over profile time [0, t_end] (see the module docstring).

    t0, t1 : (m,) start and end of each constant-acceleration piece (t1[i] == t0[i + 1])
    w0 : (m, 3) rate at each piece's start; accel : (m, 3) its acceleration (rad/s^2)
    jitter_amp_rad : (j, 3), jitter_freq_hz : (j,), jitter_phase_rad : (j, 3)
    name, digest : the file it came from and the SHA-256 of its bytes (16 hex digits)
    """

    t0: np.ndarray
    t1: np.ndarray
    w0: np.ndarray
    accel: np.ndarray
    jitter_amp_rad: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    jitter_freq_hz: np.ndarray = field(default_factory=lambda: np.zeros(0))
    jitter_phase_rad: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    name: str = ""
    digest: str = ""

    @property
    def t_end(self) -> float:
        return float(self.t1[-1])

    def linear(self, t) -> np.ndarray:
        """The piecewise-linear part (..., 3) at profile times ``t`` (ends held beyond)."""
        t = np.asarray(t, dtype=float)
        i = np.clip(np.searchsorted(self.t0, t, side="right") - 1, 0, len(self.t0) - 1)
        dt = np.clip(t - self.t0[i], 0.0, self.t1[i] - self.t0[i])
        return self.w0[i] + self.accel[i] * dt[..., None]

    def omega(self, t) -> np.ndarray:
        """Body rate (..., 3) in rad/s at profile times ``t``."""
        t = np.asarray(t, dtype=float)
        out = self.linear(t)
        for j, f in enumerate(self.jitter_freq_hz):
            w = 2 * np.pi * f
            out = out + self.jitter_amp_rad[j] * w * np.cos(w * t[..., None]
                                                            + self.jitter_phase_rad[j])
        return out

    def max_linear_rate(self, a: float, b: float) -> float:
        """max |linear part| over [a, b] (at the ends and the knots inside: it is linear)."""
        ts = np.concatenate([[a, b], self.t0[(self.t0 > a) & (self.t0 < b)],
                             self.t1[(self.t1 > a) & (self.t1 < b)]])
        # a knot may jump (a new piece's start rate): take both sides
        lo = self.linear(ts)
        hi = self.linear(np.nextafter(ts, -np.inf))
        return float(max(np.linalg.norm(lo, axis=1).max(), np.linalg.norm(hi, axis=1).max()))


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def _finite(where: str, values) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(a)):
        raise StarsmearError(f"{where}: values must be finite numbers (NaN or infinity found)")
    return a


def _vec3(where: str, value) -> np.ndarray:
    if isinstance(value, int | float) and not isinstance(value, bool):
        value = [value] * 3
    if not isinstance(value, list | tuple) or len(value) != 3 or any(
            isinstance(v, bool) or not isinstance(v, int | float) for v in value):
        raise StarsmearError(f"{where} must be three numbers [x, y, z], got {value!r}")
    return _finite(where, value)


def _from_series(where: str, t: np.ndarray, w_deg: np.ndarray) -> tuple:
    """Pieces of a linearly interpolated rate series (t strictly increasing, no gap)."""
    if len(t) < 2:
        raise StarsmearError(f"{where}: a time series needs at least two samples")
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        i = int(bad[0])
        raise StarsmearError(f"{where}: time is not increasing at sample {i + 2} "
                             f"(t = {t[i + 1]:g} s after {t[i]:g} s)")
    if t[0] != 0:
        raise StarsmearError(f"{where}: the first sample must be at t = 0 s (the start of "
                             f"frame 0's exposure), got {t[0]:g} s")
    med = float(np.median(dt))
    gap = np.flatnonzero(dt > GAP_FACTOR * med)
    if gap.size:
        i = int(gap[0])
        raise StarsmearError(f"{where}: a gap of {dt[i]:g} s between t = {t[i]:g} and "
                             f"{t[i + 1]:g} s (more than {GAP_FACTOR:g} x the median spacing "
                             f"{med:g} s)")
    w = np.radians(w_deg)
    return t[:-1], t[1:], w[:-1], np.diff(w, axis=0) / dt[:, None]


def _from_attitudes(where: str, t: np.ndarray, q: np.ndarray) -> tuple:
    """Pieces of constant rate between attitude samples (quaternions ICRS -> sensor, scalar
    first): over [t_i, t_i+1] the body rate that turns C_i into C_i+1, C_i+1 = R(-w dt) C_i."""
    from scipy.spatial.transform import Rotation

    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > 1e-6)
    if bad.size:
        raise StarsmearError(f"{where}: the quaternion of sample {int(bad[0]) + 1} is not a unit "
                             f"quaternion (norm {norm[bad[0]]:.9g})")
    C = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    t0, t1, _, _ = _from_series(where, t, np.zeros((len(t), 3)))
    dC = np.einsum("nij,nkj->nik", C[1:], C[:-1])  # C_i+1 C_i^T
    w = -Rotation.from_matrix(dC).as_rotvec() / (t1 - t0)[:, None]
    return t0, t1, w, np.zeros_like(w)


def _parse_csv(text: str, where: str) -> tuple:
    rows = [r for r in csv.reader(io.StringIO(text)) if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise StarsmearError(f"{where}: empty file")
    header = [h.strip() for h in rows[0]]
    columns = QUATERNION_COLUMNS if any(h.startswith("q") for h in header) else CSV_COLUMNS
    unknown = [h for h in header if h not in columns]
    if unknown:
        raise StarsmearError(f"{where}: unknown column(s) {unknown}; the columns are "
                             + ",".join(CSV_COLUMNS) + " (rates) or "
                             + ",".join(QUATERNION_COLUMNS) + " (attitudes)")
    missing = [c for c in columns if c not in header]
    if missing:
        raise StarsmearError(f"{where}: missing column(s) {missing}")
    cols = [header.index(c) for c in columns]
    vals = np.empty((len(rows) - 1, len(columns)))
    for n, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise StarsmearError(f"{where}: line {n} has {len(row)} fields, not {len(header)}")
        try:
            vals[n - 2] = [float(row[c]) for c in cols]
        except ValueError:
            raise StarsmearError(f"{where}: line {n} has a field that is not a number") from None
    _finite(where, vals)
    if columns is QUATERNION_COLUMNS:
        return _from_attitudes(where, vals[:, 0], vals[:, 1:])
    return _from_series(where, vals[:, 0], vals[:, 1:])


def _check_keys(where: str, table, known: set) -> dict:
    if not isinstance(table, dict):
        raise StarsmearError(f"{where} must be a table, got {table!r}")
    unknown = sorted(set(table) - known)
    if unknown:
        raise StarsmearError(f"{where}: unknown key(s) {unknown}; known: {sorted(known)}")
    return table


def _num(where: str, value, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise StarsmearError(f"{where} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise StarsmearError(f"{where} must be positive, got {value!r}")
    return float(value)


def _segments(where: str, data: dict) -> tuple:
    w = np.radians(_vec3(f"{where}: rate_deg_s", data.get("rate_deg_s", [0, 0, 0])))
    segs = data["segment"]
    if not isinstance(segs, list) or not segs:
        raise StarsmearError(f"{where}: segment must be a list of [[segment]] tables")
    t0s, t1s, w0s, accs = [], [], [], []
    t = 0.0
    for n, seg in enumerate(segs, start=1):
        sw = f"{where}: segment {n}"
        _check_keys(sw, seg, {"duration_s", "t_start_s", "t_end_s", "accel_deg_s2"})
        if "t_start_s" in seg:
            start = _num(f"{sw} t_start_s", seg["t_start_s"])
            if start > t:
                raise StarsmearError(f"{sw}: a gap from {t:g} s to its start {start:g} s")
            if start < t:
                raise StarsmearError(f"{sw}: time is not increasing (starts at {start:g} s, "
                                     f"before the previous end {t:g} s)")
        if ("duration_s" in seg) == ("t_end_s" in seg):
            raise StarsmearError(f"{sw}: give one of duration_s and t_end_s")
        end = t + _num(f"{sw} duration_s", seg["duration_s"], positive=True) \
            if "duration_s" in seg else _num(f"{sw} t_end_s", seg["t_end_s"])
        if end <= t:
            raise StarsmearError(f"{sw}: time is not increasing (ends at {end:g} s, not after "
                                 f"{t:g} s)")
        a = np.radians(_vec3(f"{sw} accel_deg_s2", seg.get("accel_deg_s2", [0, 0, 0])))
        t0s.append(t)
        t1s.append(end)
        w0s.append(w)
        accs.append(a)
        w = w + a * (end - t)
        t = end
    return np.array(t0s), np.array(t1s), np.array(w0s), np.array(accs)


def _series(where: str, table) -> tuple:
    _check_keys(f"{where}: series", table, {"t_s", "rate_deg_s"})
    for k in ("t_s", "rate_deg_s"):
        if k not in table:
            raise StarsmearError(f"{where}: series needs {k}")
    t, rates = table["t_s"], table["rate_deg_s"]
    if not isinstance(t, list) or not isinstance(rates, list) or len(t) != len(rates):
        raise StarsmearError(f"{where}: series t_s and rate_deg_s must be lists of one length")
    tt = np.array([_num(f"{where}: series t_s", v) for v in t])
    ww = np.array([_vec3(f"{where}: series rate_deg_s", v) for v in rates]).reshape(-1, 3)
    return _from_series(f"{where}: series", tt, ww)


def _jitter(where: str, data: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    amps, freqs, phases = [], [], []
    items = data.get("jitter", [])
    if not isinstance(items, list):
        raise StarsmearError(f"{where}: jitter must be a list of [[jitter]] tables")
    for n, j in enumerate(items, start=1):
        jw = f"{where}: jitter {n}"
        _check_keys(jw, j, {"amplitude_arcsec", "freq_hz", "phase_deg"})
        if "amplitude_arcsec" not in j or "freq_hz" not in j:
            raise StarsmearError(f"{jw} needs amplitude_arcsec and freq_hz")
        amps.append(_vec3(f"{jw} amplitude_arcsec", j["amplitude_arcsec"]) * _ARCSEC)
        freqs.append(_num(f"{jw} freq_hz", j["freq_hz"], positive=True))
        phases.append(np.radians(_vec3(f"{jw} phase_deg", j.get("phase_deg", [0, 0, 0]))))
    if "jitter_psd" in data:
        psd = _check_keys(f"{where}: jitter_psd", data["jitter_psd"],
                          {"freq_hz", "psd_arcsec2_hz", "seed"})
        for k in ("freq_hz", "psd_arcsec2_hz"):
            if not isinstance(psd.get(k), list) or not psd[k]:
                raise StarsmearError(f"{where}: jitter_psd needs a list {k}")
        f = np.array([_num(f"{where}: jitter_psd freq_hz", v, positive=True)
                      for v in psd["freq_hz"]])
        if len(psd["psd_arcsec2_hz"]) != len(f):
            raise StarsmearError(f"{where}: jitter_psd psd_arcsec2_hz needs one value per "
                                 "frequency")
        if np.any(np.diff(f) <= 0):
            raise StarsmearError(f"{where}: jitter_psd freq_hz is not increasing")
        p = np.array([_vec3(f"{where}: jitter_psd psd_arcsec2_hz", v) for v in psd["psd_arcsec2_hz"]])
        if np.any(p < 0):
            raise StarsmearError(f"{where}: jitter_psd psd_arcsec2_hz must not be negative")
        seed = psd.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise StarsmearError(f"{where}: jitter_psd seed must be a whole number >= 0")
        if len(f) == 1:
            df = np.array([f[0]])
        else:
            edges = np.concatenate([[f[0] - (f[1] - f[0]) / 2], (f[1:] + f[:-1]) / 2,
                                    [f[-1] + (f[-1] - f[-2]) / 2]])
            df = np.diff(np.maximum(edges, 0.0))
        rng = np.random.default_rng([int(seed), 0x5D])
        ph = rng.uniform(0, 2 * np.pi, size=(len(f), 3))
        for i in range(len(f)):
            amps.append(np.sqrt(2.0 * p[i] * df[i]) * _ARCSEC)
            freqs.append(float(f[i]))
            phases.append(ph[i])
    return (np.array(amps).reshape(-1, 3), np.array(freqs, dtype=float),
            np.array(phases).reshape(-1, 3))


def _parse_toml(text: str, where: str) -> tuple:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StarsmearError(f"{where} is not valid TOML: {exc}") from None
    _check_keys(where, data, _TOML_KEYS)
    if ("segment" in data) == ("series" in data):
        raise StarsmearError(f"{where}: give either [[segment]] tables or one [series]")
    if "series" in data:
        if "rate_deg_s" in data:
            raise StarsmearError(f"{where}: rate_deg_s goes with [[segment]]; a [series] "
                                 "holds its own rates")
        pieces = _series(where, data["series"])
    else:
        pieces = _segments(where, data)
    return pieces + _jitter(where, data)


def parse_motion(data: bytes, name: str, *, kind: str | None = None) -> MotionProfile:
    """A profile from a file's bytes; ``kind`` "csv" or "toml" (default: by ``name``'s suffix)."""
    kind = kind or Path(name).suffix.lower().lstrip(".")
    where = f"motion file {name}"
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise StarsmearError(f"{where} is not UTF-8 text") from None
    if kind == "csv":
        parts = _parse_csv(text, where) + (np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)))
    elif kind == "toml":
        parts = _parse_toml(text, where)
    else:
        raise StarsmearError(f"{where}: a motion file is .csv or .toml")
    t0, t1, w0, acc, ja, jf, jp = parts
    return MotionProfile(t0=np.asarray(t0, float), t1=np.asarray(t1, float),
                         w0=np.asarray(w0, float).reshape(-1, 3),
                         accel=np.asarray(acc, float).reshape(-1, 3), jitter_amp_rad=ja,
                         jitter_freq_hz=jf, jitter_phase_rad=jp, name=Path(name).name,
                         digest=_digest(data))


def load_motion(path: str | Path) -> MotionProfile:
    """:func:`parse_motion` of a file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise StarsmearError(f"motion file not found: {path}") from None
    except IsADirectoryError:
        raise StarsmearError(f"motion file {path} is a folder") from None
    except OSError as exc:
        raise StarsmearError(f"cannot read motion file {path}: {exc.strerror}") from None
    return parse_motion(data, str(path))


_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)


@dataclass(frozen=True, eq=False)
class ProfileMotion:
    """A :class:`MotionProfile` seen from one frame: t from that frame's mid-exposure.

    omega(t) = base_rate_rad_s + profile.omega(offset_s + t).  ``rate_rad_s`` is the rate
    at mid-exposure (the FITS ``RATE_X/Y/Z`` and the index record it), ``accel_rad_s2`` the
    linear part's acceleration there; the ``jitter_*`` attributes of
    :class:`sim.attitude.AngularMotion` are zero (the profile's jitter is in ``omega``;
    the file and its digest are recorded with the frame).
    """

    profile: MotionProfile
    offset_s: float
    base_rate_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))

    is_constant = False
    jitter_amp_rad = _ZERO3
    jitter_freq_hz = _ZERO3
    jitter_phase_rad = _ZERO3

    def omega(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        return self.base_rate_rad_s + self.profile.omega(t + self.offset_s)

    @property
    def rate_rad_s(self) -> np.ndarray:
        return self.omega(0.0)

    @property
    def accel_rad_s2(self) -> np.ndarray:
        p = self.profile
        i = int(np.clip(np.searchsorted(p.t0, self.offset_s, side="right") - 1, 0, len(p.t0) - 1))
        return p.accel[i].copy()

    def shifted(self, t0_s: float) -> ProfileMotion:
        """omega'(t) = omega(t + t0_s)."""
        return ProfileMotion(self.profile, self.offset_s + float(t0_s), self.base_rate_rad_s)

    def sweep_rad(self, half_t: float) -> float:
        """An upper bound of the angle turned between t = 0 and t = +-half_t."""
        p = self.profile
        lin = p.max_linear_rate(self.offset_s - half_t, self.offset_s + half_t)
        base = float(np.linalg.norm(self.base_rate_rad_s))
        w = 2 * np.pi * p.jitter_freq_hz
        jit = np.abs(p.jitter_amp_rad) * np.minimum(1.0, w * half_t)[:, None]
        return (lin + base) * half_t + 2.0 * float(np.linalg.norm(jit.sum(axis=0)))

    def max_rate_rad_s(self, t_lo: float, t_hi: float) -> float:
        """An upper bound of |omega| over [t_lo, t_hi] (frame time)."""
        p = self.profile
        jit = float(np.linalg.norm((np.abs(p.jitter_amp_rad)
                                    * (2 * np.pi * p.jitter_freq_hz)[:, None]).sum(axis=0)))
        return (p.max_linear_rate(self.offset_s + t_lo, self.offset_s + t_hi)
                + float(np.linalg.norm(self.base_rate_rad_s)) + jit)

    def check_covers(self, t_lo: float, t_hi: float, *, what: str = "the sequence") -> None:
        """Refuse a profile that does not cover frame times [t_lo, t_hi]."""
        lo, hi = self.offset_s + t_lo, self.offset_s + t_hi
        tol = 1e-9 * max(1.0, abs(hi))
        if lo < -tol or hi > self.profile.t_end + tol:
            raise StarsmearError(
                f"motion file {self.profile.name} covers 0 to {self.profile.t_end:g} s; "
                f"{what} needs 0 to {hi - lo + max(0.0, lo):g} s")


def sequence_motion(profile: MotionProfile, sensor, exposure_s: float,
                    base_rate_rad_s=None) -> ProfileMotion:
    """The motion of frame 0 of a sequence driven by ``profile`` (t = 0 at its mid-exposure,
    profile time 0 where its light starts), plus a constant ``base_rate_rad_s``."""
    from .scene import span_s

    base = np.zeros(3) if base_rate_rad_s is None else np.asarray(base_rate_rad_s, dtype=float)
    return ProfileMotion(profile, 0.5 * span_s(sensor, exposure_s), base.reshape(3))
