"""Detector noise: background, dark current, fixed patterns, shot and read noise, cosmics.

Per pixel, for an exposure T (electrons)::

    lambda = (S + B T) * G + D T              expected charge
    e      = Poisson(lambda) + N(0, sigma_r^2) + cosmic-ray charge
    e      = min(e, full well)

S: star signal (e-), B: sky/stray-light background (e-/px/s), G: PRNU gain
map (1 + prnu_rms * N(0, 1), multiplicative, photo-charge only), D: dark map
(dark current + DSNU * N(0, 1), clipped at 0, plus ``hot_pixel_e_per_s`` on a
``hot_pixel_fraction`` of the pixels).  G and D are *fixed patterns*: drawn
from ``Sensor.fpn_seed`` once per sensor, the same in every frame, and a
window takes them at its own pixel coordinates.

Fast shot + read noise.  ``Generator.poisson`` on 1024^2 pixels takes
~44 ms, so the Poisson + Gaussian sum is replaced by a normal
N(lambda, lambda + sigma_r^2) wherever that is accurate: where the skewness
of the sum, gamma = lambda / (lambda + sigma_r^2)^(3/2), is at most
``max_skew`` (default 0.02; the normal matches mean and variance exactly,
and the third cumulant is the first to differ).  Elsewhere the pixel gets an
exact Poisson draw plus the Gaussian read noise.  gamma peaks at
lambda = 2 sigma_r^2 with 0.385 / sigma_r, so with read noise above ~19 e-
every pixel takes the fast path; with no read noise, pixels below
lambda = 1 / max_skew^2 = 2500 e- are exact.  Without read noise the normal
values are rounded to whole electrons.

Cosmic rays / protons: a Poisson number of hits (rate x detector area x T),
uniform positions and directions, straight in-plane tracks of length
U(0, ``COSMIC_MAX_LENGTH_PX``) px depositing ``COSMIC_E_PER_PX`` e- per px
of track (log-normal, 50 % scatter), sampled every 0.25 px.  The default
rate is 0 (the paper's data were a ground test, where muons give ~0.003
hits per 50 ms frame); ~5 /cm^2/s is a quiet-LEO value.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .adc import dn_px
from .sensor import Sensor

__all__ = ["DetectorEffects", "FixedPatterns", "fixed_patterns", "dark_map", "expected_charge",
           "charge_noise_adc",
           "pixel_variance", "shot_and_read", "standard_normal", "cosmic_charge", "exact_poisson_range",
           "COSMIC_E_PER_PX", "COSMIC_MAX_LENGTH_PX"]

log = logging.getLogger(__name__)

COSMIC_E_PER_PX = 1500.0
COSMIC_MAX_LENGTH_PX = 8.0


@dataclass(frozen=True, kw_only=True)
class DetectorEffects:
    """Switches for each detector effect (all on by default).

    The magnitudes live in :class:`sim.sensor.Sensor`; a switch off removes
    the effect even when the sensor's value is non-zero.
    """

    background: bool = True
    dark_current: bool = True
    prnu: bool = True
    dsnu: bool = True
    hot_pixels: bool = True
    shot_noise: bool = True
    read_noise: bool = True
    cosmic_rays: bool = True
    full_well: bool = True

    @classmethod
    def none(cls) -> DetectorEffects:
        """Everything off: the expected star signal only."""
        return cls(**{k: False for k in cls.__dataclass_fields__})


@dataclass(frozen=True, eq=False)
class FixedPatterns:
    """Per-pixel fixed patterns of one sensor, (height, width) float32 (read-only).

    gain : PRNU gain map, 1 + prnu_rms * N(0, 1)
    dsnu_e_per_s : DSNU offsets of the dark current, dsnu_rms * N(0, 1)
    hot : bool map of the hot pixels
    """

    gain: np.ndarray
    dsnu_e_per_s: np.ndarray
    hot: np.ndarray


@functools.lru_cache(maxsize=4)
def fixed_patterns(sensor: Sensor) -> FixedPatterns:
    """The fixed patterns of ``sensor`` (cached; a pure function of the sensor).

    Drawn from ``default_rng(sensor.fpn_seed)`` in a fixed order (PRNU, DSNU,
    hot pixels), every component always drawn, so switching one off does not
    change the others.
    """
    rng = np.random.default_rng(sensor.fpn_seed)
    shape = (sensor.height_px, sensor.width_px)
    gain = np.float32(1.0) + np.float32(sensor.prnu_rms) * rng.standard_normal(
        shape, dtype=np.float32)
    dsnu = np.float32(sensor.dsnu_rms_e_per_s) * rng.standard_normal(shape, dtype=np.float32)
    hot = rng.random(shape, dtype=np.float32) < sensor.hot_pixel_fraction
    for a in (gain, dsnu, hot):
        a.setflags(write=False)
    return FixedPatterns(gain=gain, dsnu_e_per_s=dsnu, hot=hot)


@functools.lru_cache(maxsize=8)
def dark_map(sensor: Sensor, *, dark: bool, dsnu: bool, hot: bool) -> np.ndarray | None:
    """Per-pixel dark current (e-/s, float32, read-only): max(0, D + DSNU) + hot; None if 0."""
    fp = fixed_patterns(sensor)
    d = np.full((sensor.height_px, sensor.width_px),
                sensor.dark_current_e_per_s if dark else 0.0, dtype=np.float32)
    if dsnu and sensor.dsnu_rms_e_per_s > 0:
        d += fp.dsnu_e_per_s
        np.maximum(d, 0.0, out=d)
    if hot and sensor.hot_pixel_fraction > 0:
        d += fp.hot * np.float32(sensor.hot_pixel_e_per_s)
    if not d.any():
        return None
    d.setflags(write=False)
    return d


@njit(inline="always")
def _charge_px(s, add_bg, bg, has_gain, g, has_dark, d, T, add_du, du):
    """lambda of one pixel from its star electrons ``s`` (float32 operations, in order)."""
    v = np.float32(s)
    if add_bg:
        v += bg
    if has_gain:
        v *= g
    if has_dark:
        v += d * T
    elif add_du:
        v += du
    return v


@njit(cache=True, fastmath=False)
def _charge(signal, org, H, W, bg, add_bg, gain, dark, T, du, add_du, out, z, s2, scale, bias,
            biased, top, dn):
    """Compiled: lambda of every pixel of the (m, ny, nx) blocks at ``org`` (x, y), in float32.

    ``lam = float32(S)``, ``+ bg`` (if ``add_bg``), ``* G`` (if ``gain`` is a
    (H, W) map, not (0, 0)), ``+ D T`` (if ``dark`` is a map) or ``+ du`` (if
    ``add_du``): the float32 operations of numpy's ``lam += bg; lam *= G;
    lam += D * T`` in that order (:func:`_charge_px`), into ``out``.  With normals ``z``
    (not empty), each pixel goes on through the normal path of :func:`shot_and_read`
    and the ADC (:func:`sim.adc.dn_px`: ``scale, bias, biased, top``) into ``dn``
    instead: the bits of the three steps one by one, without their float32 images
    (:func:`sim.detector.detector_chain`).  Flat unsigned indices let the rows vectorise.
    Raises ValueError for a block not on the H x W detector.
    """
    m, ny, nx = signal.shape
    for w in range(m):
        if org[w, 0] < 0 or org[w, 1] < 0 or org[w, 0] + nx > W or org[w, 1] + ny > H:
            raise ValueError("a window is not fully on the detector")
    sf = signal.reshape(-1)
    gf = gain.reshape(-1)
    df = dark.reshape(-1)
    of = out.reshape(-1)
    has_gain, has_dark, fused = gain.size > 0, dark.size > 0, z.size > 0
    one = np.float32(1.0)
    for w in range(m):
        for r in range(ny):
            o = np.uint64((w * ny + r) * nx)
            g = np.uint64((org[w, 1] + r) * W + org[w, 0])
            for c in range(np.uint64(nx)):
                lam = _charge_px(sf[o + c], add_bg, bg, has_gain, gf[g + c] if has_gain else one,
                                has_dark, df[g + c] if has_dark else one, T, add_du, du)
                if fused:
                    dn[o + c] = dn_px(_normal_charge_px(z[o + c], lam, s2, False), scale, bias,
                                      biased, top)
                else:
                    of[o + c] = lam


_NO_NORMALS = np.zeros(0, np.float32)
_NO_DN = np.zeros(0, np.uint16)


def _charge_args(signal_e: np.ndarray, sensor: Sensor, *, exposure_s: float,
                effects: DetectorEffects, origins_xy=None) -> tuple:
    """The arguments of :func:`_charge` after ``out``: (blocks, org, H, W, bg, add_bg, gain,
    dark, T, du, add_du) for :func:`expected_charge` (and the fused detector chain)."""
    S = np.asarray(signal_e)
    if origins_xy is None:
        blocks, org = S.reshape((1,) + S.shape), np.zeros((1, 2), np.int64)
    else:
        blocks = S
        org = np.ascontiguousarray(np.reshape(origins_xy, (-1, 2)), dtype=np.int64)
    none = np.zeros((0, 0), np.float32)
    bg = effects.background and sensor.background_e_per_px_per_s > 0
    gain = fixed_patterns(sensor).gain if effects.prnu and sensor.prnu_rms > 0 else none
    d = dark_map(sensor, dark=effects.dark_current, dsnu=effects.dsnu, hot=effects.hot_pixels)
    uniform = d is not None and not (effects.dsnu and sensor.dsnu_rms_e_per_s > 0) and not (
        effects.hot_pixels and sensor.hot_pixel_fraction > 0)
    return (np.ascontiguousarray(blocks), org, sensor.height_px, sensor.width_px,
            np.float32(sensor.background_e_per_px_per_s * exposure_s), bg, gain,
            none if d is None or uniform else d, np.float32(exposure_s),
            np.float32(sensor.dark_current_e_per_s * exposure_s), uniform)


def expected_charge(signal_e: np.ndarray, sensor: Sensor, *, exposure_s: float,
                    effects: DetectorEffects, origins_xy=None) -> np.ndarray:
    """lambda = (S + B T) G + D T for a full frame or a stack of windows.

    Parameters
    ----------
    signal_e : array
        Expected star electrons, (H, W) for a frame, (n, N, N) for windows.
    origins_xy : (n, 2) int array, optional
        For a (n, N, N) stack: detector pixel (x, y) of each window's [0, 0];
        the fixed patterns are taken there.

    Returns
    -------
    float32 array of the same shape (a new array).

    Raises
    ------
    ValueError
        For a window not fully on the detector.
    """
    args = _charge_args(signal_e, sensor, exposure_s=exposure_s, effects=effects,
                       origins_xy=origins_xy)
    lam = np.empty(np.shape(signal_e), np.float32)
    _charge(*args, lam.reshape(args[0].shape), _NO_NORMALS, np.float32(0.0), np.float32(1.0),
            np.float32(0.0), False, np.float32(0.0), _NO_DN)
    return lam


def charge_noise_adc(signal_e: np.ndarray, sensor: Sensor, *, exposure_s: float,
                     effects: DetectorEffects, z: np.ndarray, read_noise_e: float, adc: tuple,
                     origins_xy=None) -> np.ndarray:
    """uint16 grey levels of :func:`expected_charge`, then :func:`shot_and_read`'s normal path
    with the normals ``z`` (every pixel), then the ADC ``adc`` (:func:`sim.adc.adc_args`),
    in one compiled pass (:func:`_charge`)."""
    args = _charge_args(signal_e, sensor, exposure_s=exposure_s, effects=effects,
                       origins_xy=origins_xy)
    dn = np.empty(np.shape(signal_e), np.uint16)
    _charge(*args, np.zeros((0, 0, 0), np.float32), np.ascontiguousarray(z).reshape(-1),
            np.float32(read_noise_e * read_noise_e), *adc, dn.reshape(-1))
    return dn


def pixel_variance(signal_e, background_e=0.0, *, read_noise_e: float,
                   adc_gain_e_per_dn: float = 0.0, prnu_rms: float = 0.0,
                   fixed_offset_rms_e: float = 0.0):
    """Variance (e-^2) of a pixel's read-out charge: the one noise-variance model.

    ``var = (S + B) + sigma_r^2 + g^2 / 12 + (prnu_rms S)^2 + fixed_offset_rms_e^2``

    Poisson shot noise of the expected charge S + B (star signal plus sky and
    dark, e-), Gaussian read noise sigma_r, the uniform quantisation of one
    ADC step g = ``adc_gain_e_per_dn`` (0: none), and optionally the fixed
    patterns as if random from pixel to pixel (PRNU on the star signal, an
    offset rms such as DSNU * T).  It is the variance of the chain of
    :func:`sim.detector.detector_chain` (before the full-well clip; tested by a
    Monte Carlo in tests/test_physics_models.py), and is used by the truth's
    ``PEAK_SNR`` (:mod:`sim.render`), the ``mlfit`` weights and the Cramer-Rao
    bound (:mod:`extract.crlb`).  Broadcasting; the terms are added in the
    order written.
    """
    S = np.asarray(signal_e, dtype=float)
    var = S + background_e + read_noise_e ** 2 + adc_gain_e_per_dn ** 2 / 12.0
    if prnu_rms:
        var = var + (prnu_rms * S) ** 2
    if fixed_offset_rms_e:
        var = var + fixed_offset_rms_e ** 2
    return var


@functools.lru_cache(maxsize=64)
def exact_poisson_range(read_noise_e: float, max_skew: float) -> tuple[float, float]:
    """The lambda interval where the normal approximation is *not* used.

    gamma(lambda) = lambda / (lambda + s^2)^1.5 > max_skew on (lo, hi); empty
    (0, 0) when its maximum 0.385 / s is below max_skew.
    """
    s2 = read_noise_e ** 2
    if s2 == 0:
        return 0.0, 1.0 / max_skew ** 2
    peak = 2 * s2
    if peak / (3 * s2) ** 1.5 <= max_skew:
        return 0.0, 0.0

    def g(lam):
        return lam / (lam + s2) ** 1.5 - max_skew

    def root(a, b):  # bisection, g(a) and g(b) of opposite signs
        for _ in range(200):
            m = 0.5 * (a + b)
            if (g(m) > 0) == (g(a) > 0):
                a = m
            else:
                b = m
        return 0.5 * (a + b)
    hi = peak
    while g(hi) > 0:
        hi *= 2
    return root(0.0, peak), root(peak, hi)


def standard_normal(rng: np.random.Generator, shape) -> np.ndarray:
    """Standard normal float32 variates by a compiled Box-Muller transform.

    ~4x faster than ``Generator.standard_normal(dtype=np.float32)`` (whose
    ziggurat is a scalar loop): one 64-bit raw word of ``rng``'s bit generator
    per pair, split into two 32-bit integers k1, k2; the pair is
    sqrt(-2 ln u1) (cos, sin)(2 pi k2 / 2^32) with u1 = (k1 + 1/2) 2^-32, in float32
    (:func:`_box_muller`: polynomial log, sin and cos, written so that they
    vectorise; the angle is reduced to an octant exactly, in the integer k2).
    This is the exact normal distribution except that (i) |z| never exceeds
    sqrt(2 ln 2^33) = 6.76 (the true probability beyond is 1.4e-11 per variate,
    ~1.5e-5 per 1024^2 frame) and (ii) u1 is rounded to float32 (24 bits), which
    only quantises |z| below ~1e-3.  Against the float64 evaluation of the same
    formula rounded to float32, 47 % of the variates are equal and the largest
    difference is 4.1e-5 (from (ii)).  Deterministic for a given generator state,
    and the same on any x86-64 or ARM CPU (no fused multiply-add, no
    reassociation); consumes ceil(n / 2) raw words.  Tested in tests/test_noise.py
    (moments, quantiles, tail mass, independence, the float64 formula).
    """
    shape = tuple(np.atleast_1d(shape)) if not isinstance(shape, tuple) else shape
    n = int(np.prod(shape, dtype=np.int64))
    h = (n + 1) // 2
    w = rng.bit_generator.random_raw(h).view(np.uint32)
    out = np.empty(2 * h, dtype=np.float32)
    _box_muller(w, out, np.empty(min(h, 2048) or 1, dtype=np.float32))
    return out[:n].reshape(shape)


_F32 = np.float32
#: Taylor coefficients of sin (a^3 .. a^9) and cos (a^2 .. a^10) on [0, pi/4], and of
#: ln m = 2 atanh(f) (f^3 .. f^9, f = (m - 1) / (m + 1), |f| <= 0.172): truncation errors
#: 2.5e-9, 1.1e-10 and 6e-10, below float32's resolution.
_S3, _S5, _S7, _S9 = (_F32((-1) ** k / math.factorial(2 * k + 1)) for k in range(1, 5))
_C2, _C4, _C6, _C8, _C10 = (_F32((-1) ** k / math.factorial(2 * k)) for k in range(1, 6))
_L3, _L5, _L7, _L9 = (_F32(2.0 / k) for k in (3, 5, 7, 9))
_LN2, _SQRT2 = _F32(math.log(2.0)), _F32(math.sqrt(2.0))
_OCTANT = _F32((math.pi / 4) * 2.0 ** -29)  # radians per unit of the folded angle (<= 2^29)


@njit(cache=True, fastmath=False, error_model="numpy")
def _box_muller(w, out, buf):
    """Compiled, for :func:`standard_normal`: out[i], out[h + i] = r (cos, sin) from the
    words w[i] (radius) and w[h + i] (angle), in blocks of ``buf``'s length (float32).

    Radius: u1 = float32(k1) + 1/2 times 2^-32 (as float32 bits: exponent e and mantissa
    m in [1, 2), folded to [sqrt(2)/2, sqrt(2))), ln u1 = (e - 32) ln 2 + 2 atanh(f).
    Angle: the top two bits of k2 are the quadrant; the low 30 are the angle in it, folded
    onto [0, pi/4] (sin and cos swap beyond), so that no float range reduction is needed.
    """
    h = out.shape[0] // 2
    bits = buf.view(np.uint32)
    one, two, half = np.float32(1.0), np.float32(2.0), np.float32(0.5)
    for s0 in range(0, h, buf.shape[0]):
        e = min(buf.shape[0], h - s0)
        ws = w[s0:s0 + e]
        for j in range(e):
            buf[j] = np.float32(ws[j]) + half
        for j in range(e):
            b = bits[j]
            ex = np.float32(np.int32(b >> np.uint32(23)) - 159)  # the exponent of u1 = x 2^-32
            bits[j] = (b & np.uint32(0x7FFFFF)) | np.uint32(0x3F800000)  # mantissa in [1, 2)
            m = buf[j]
            big = m > _SQRT2
            m = m * half if big else m
            ex = ex + one if big else ex
            f = (m - one) / (m + one)
            f2 = f * f
            ln_m = f * (two + f2 * (_L3 + f2 * (_L5 + f2 * (_L7 + f2 * _L9))))
            buf[j] = np.sqrt(np.float32(-2.0) * (ln_m + ex * _LN2))
        wa, oc, os = w[h + s0:h + s0 + e], out[s0:s0 + e], out[h + s0:h + s0 + e]
        for j in range(e):
            k = wa[j]
            q = k >> np.uint32(30)
            rem = np.int32(k & np.uint32(0x3FFFFFFF))
            upper = rem >= np.int32(1 << 29)  # beyond pi/4 in the quadrant: fold
            a = np.float32(np.int32(1 << 30) - rem if upper else rem) * _OCTANT
            a2 = a * a
            sa = a + a * a2 * (_S3 + a2 * (_S5 + a2 * (_S7 + a2 * _S9)))
            ca = one + a2 * (_C2 + a2 * (_C4 + a2 * (_C6 + a2 * (_C8 + a2 * _C10))))
            c1 = sa if upper else ca
            s1 = ca if upper else sa
            odd = (q & np.uint32(1)) != np.uint32(0)  # quadrants 1, 3: (c, s) -> (-s, c), (s, -c)
            c2 = s1 if odd else c1
            s2 = c1 if odd else s1
            c = -c2 if ((q == np.uint32(1)) | (q == np.uint32(2))) else c2
            s = -s2 if q >= np.uint32(2) else s2
            r = buf[j]
            oc[j] = r * c
            os[j] = r * s


@njit(cache=True, fastmath=False)
def _normal_charge(lam, s2, whole, z):
    """Compiled, in place: z = z sqrt(lam + s2) + lam (float32), rounded and >= 0 if ``whole``.

    The float32 operations of numpy's ``sd = lam + s2; sqrt(sd); z *= sd; z += lam``.
    """
    for i in range(np.uint64(z.shape[0])):
        z[i] = _normal_charge_px(z[i], lam[i], s2, whole)


@njit(inline="always")
def _normal_charge_px(z, lam, s2, whole):
    """One pixel of :func:`_normal_charge` (float32)."""
    v = z * np.sqrt(lam + s2) + lam
    if whole:
        v = max(np.rint(v), np.float32(0.0))
    return v


def shot_and_read(lam: np.ndarray, sensor: Sensor, *, effects: DetectorEffects,
                  rng: np.random.Generator, max_skew: float = 0.02) -> np.ndarray:
    """Poisson shot noise plus Gaussian read noise on expected charge ``lam`` (float32).

    See the module docstring for the normal approximation and its criterion.
    One normal variate per pixel (:func:`standard_normal`): it is the whole
    noise of a normal-path pixel and the read noise of an exact-Poisson pixel.
    """
    lam = np.asarray(lam, dtype=np.float32)
    sr = sensor.read_noise_e if effects.read_noise else 0.0
    if not effects.shot_noise:
        out = lam.copy()
        if sr > 0:
            z = standard_normal(rng, lam.shape)
            z *= np.float32(sr)
            out += z
        return out
    lo, hi = exact_poisson_range(float(sr), max_skew)
    exact = None
    if hi > lo:
        exact = np.flatnonzero((lam > lo) & (lam < hi) if lo > 0 else lam < hi)
        if exact.size == lam.size:  # every pixel exact: no normal path at all
            e = rng.poisson(lam.reshape(-1)).astype(np.float32)
            if sr > 0:
                z = standard_normal(rng, lam.size)
                z *= np.float32(sr)
                e += z
            return e.reshape(lam.shape)
    out = standard_normal(rng, lam.shape)
    if exact is not None and exact.size and sr > 0:
        z = out.reshape(-1)[exact]  # a copy: the exact pixels' own variates
    _normal_charge(np.ascontiguousarray(lam).reshape(-1), np.float32(sr * sr), sr == 0,
                   out.reshape(-1))
    if exact is not None and exact.size:
        e = rng.poisson(lam.reshape(-1)[exact]).astype(np.float32)
        if sr > 0:
            e += np.float32(sr) * z
        out.reshape(-1)[exact] = e
    return out


def cosmic_charge(shape: tuple[int, ...], sensor: Sensor, *, exposure_s: float,
                  rng: np.random.Generator, area_px: float | None = None) -> np.ndarray | None:
    """Cosmic-ray charge on a (H, W) image, or None when there are no hits.

    For a stack of windows (n, N, N) pass ``area_px`` = n N^2; tracks are then
    placed uniformly over the windows and clipped to each window.
    """
    rate = sensor.cosmic_rate_per_cm2_s
    if rate <= 0:
        return None
    px_cm2 = (sensor.pixel_pitch_um * 1e-4) ** 2
    area = float(np.prod(shape)) if area_px is None else area_px
    n_hits = rng.poisson(rate * area * px_cm2 * exposure_s)
    if n_hits == 0:
        return None
    ny, nx = shape[-2], shape[-1]
    nwin = int(np.prod(shape[:-2])) if len(shape) > 2 else 1
    win = rng.integers(0, nwin, n_hits)
    x = rng.uniform(-0.5, nx - 0.5, n_hits)
    y = rng.uniform(-0.5, ny - 0.5, n_hits)
    ang = rng.uniform(0, 2 * math.pi, n_hits)
    length = rng.uniform(0, COSMIC_MAX_LENGTH_PX, n_hits)
    per_px = COSMIC_E_PER_PX * rng.lognormal(0.0, 0.5, n_hits)
    out = np.zeros(shape, dtype=np.float32)
    flat = out.reshape(nwin, ny, nx)
    for i in range(n_hits):
        m = max(1, int(math.ceil(length[i] / 0.25)))
        f = (np.arange(m) + 0.5) / m - 0.5
        xs = np.rint(x[i] + f * length[i] * math.cos(ang[i])).astype(int)
        ys = np.rint(y[i] + f * length[i] * math.sin(ang[i])).astype(int)
        ok = (xs >= 0) & (xs < nx) & (ys >= 0) & (ys < ny)
        q = per_px[i] * max(length[i], 0.25) / m
        np.add.at(flat[win[i]], (ys[ok], xs[ok]), np.float32(q))
    log.debug("cosmic rays: %d hits", n_hits)
    return out
