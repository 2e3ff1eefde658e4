"""Frame files: FITS (CONTRACT.md layout) and .npz, with readers.

FITS layout:

* Primary HDU: the image (uint16 grey levels, or float32 electrons with
  ``IDEAL = T``); the TAN (+SIP) WCS of the mid-exposure attitude
  (:func:`sim.wcs.wcs_header`, 1-based CRPIX); ``DATE-OBS`` (mid-exposure),
  ``EXPTIME`` (s), ``RATE_X/Y/Z`` (deg/s), ``SEED``; the sensor as
  ``HIERARCH SENSOR <FIELD>`` cards and the motion's acceleration / jitter as
  ``HIERARCH MOTION <NAME>_<AXIS>`` cards (SI units, as in the dataclasses); a
  maneuver from a file (:mod:`sim.motion`) adds ``MOTFILE`` (its name), ``MOTSHA``
  (the SHA-256 of its bytes, 16 hex digits) and ``MOTTIME`` (the profile time of the
  mid-exposure); ``RATE_X/Y/Z`` are then the rate at mid-exposure and the ``MOTION
  ACCEL`` cards the acceleration there (the jitter cards are zero: the file has it).
* Extension ``TRUTH``: binary table of :data:`sim.frame.TRUTH_DTYPE`
  (pixel columns 0-based, the project convention).
* Extension ``ATTITUDE``: (3, 3, 3) float64 image, the ICRS -> sensor
  matrices at start, mid and end of the exposure.
"""

from __future__ import annotations

import io
import json
import logging
import math
import warnings
from functools import lru_cache
from pathlib import Path

import numpy as np
from astropy.io import fits
from astropy.io.fits.card import _format_value  # astropy's value formatting (cards)

from ..core.errors import StarsmearError
from .attitude import AngularMotion
from .frame import TRUTH_DTYPE, Frame
from .sensor import Sensor

__all__ = ["write_fits", "write_fits_astropy", "read_frame", "write_npz", "read_npz", "fits_hdulist",
           "primary_header"]

log = logging.getLogger(__name__)

_MOTION = ("accel_rad_s2", "jitter_amp_rad", "jitter_freq_hz", "jitter_phase_rad")


def _frame_cards(frame: Frame) -> list[tuple]:
    """(keyword, value[, comment]) of the cards that change from frame to frame (after the WCS)."""
    cards = [("DATE-OBS", frame.epoch, "mid-exposure, UTC"),
             ("EXPTIME", float(frame.exposure_s), "[s] exposure time")]
    for axis, w in zip("XYZ", np.degrees(frame.motion.rate_rad_s)):
        cards.append((f"RATE_{axis}", float(np.round(w, 12)),
                      f"[deg/s] body rate about sensor {axis.lower()}"))
    profile = getattr(frame.motion, "profile", None)
    if profile is not None:  # a maneuver from a file (sim.motion): which file, and where in it
        cards.append(("MOTFILE", profile.name[-60:], "motion profile file"))
        cards.append(("MOTSHA", profile.digest, "SHA-256 of the motion file (first 16 hex)"))
        cards.append(("MOTTIME", float(frame.motion.offset_s), "[s] profile time of mid-exposure"))
    cards.append(("SEED", -1 if frame.seed is None else int(frame.seed),
                  "noise seed (-1: none given)"))
    cards.append(("IDEAL", bool(frame.ideal), "expected electrons, no noise/quantisation"))
    cards.append(("BUNIT", "electron" if frame.ideal else "adu"))
    return cards


def _sensor_items(sensor: Sensor) -> tuple:
    """``sensor.to_mapping()``'s items, kept on the (frozen) sensor object itself: not in a
    cache keyed by equality, where 1 and 1.0 or 0.0 and -0.0 would share one entry."""
    items = sensor.__dict__.get("_fits_items")
    if items is None:
        items = tuple(sensor.to_mapping().items())
        object.__setattr__(sensor, "_fits_items", items)
    return items


def _fixed_key(frame: Frame) -> tuple:
    m = frame.motion
    return (_sensor_items(frame.sensor),
            tuple(tuple(float(v) for v in getattr(m, name)) for name in _MOTION))


def _cache_key(key: tuple) -> tuple:
    """``key`` with each value's type and repr: 0.0 and -0.0, 1 and 1.0 and True differ."""
    sensor_items, motion_values = key
    return (tuple((k, type(v).__name__, repr(v)) for k, v in sensor_items),
            tuple(tuple(repr(v) for v in values) for values in motion_values))


def primary_header(frame: Frame) -> fits.Header:
    """The primary HDU's own cards (WCS, instant, exposure, rate, seed, sensor, motion)."""
    from .wcs import wcs_header

    hdr = fits.Header()
    hdr.extend(wcs_header(frame.attitude_mid, frame.sensor), update=True)
    for card in _frame_cards(frame):
        hdr[card[0]] = card[1:] if len(card) > 2 else card[1]
    hdr.extend(_fixed_cards(*_fixed_key(frame)))
    return hdr


def _fixed_cards(sensor_items: tuple, motion_values: tuple) -> list[fits.Card]:
    """The ``HIERARCH SENSOR`` / ``HIERARCH MOTION`` cards."""
    hdr = fits.Header()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fits.verify.VerifyWarning)
        for k, v in sensor_items:
            hdr[f"HIERARCH SENSOR {k.upper()}"] = v
        for name, values in zip(_MOTION, motion_values):
            for axis, v in zip("XYZ", values):
                hdr[f"HIERARCH MOTION {name.upper()}_{axis}"] = v
    return list(hdr.cards)


_FIXED_TEXT: dict = {}


def _fixed_text(key: tuple) -> str:
    """:func:`_fixed_cards` as card images, verified (the same for every frame of a sequence)."""
    ck = _cache_key(key)
    text = _FIXED_TEXT.get(ck)
    if text is None:
        cards = _fixed_cards(*key)
        for card in cards:
            card.verify("exception")
        text = "".join(card.image for card in cards)
        if len(_FIXED_TEXT) >= 16:
            _FIXED_TEXT.clear()
        _FIXED_TEXT[ck] = text
    return text


def card_image(keyword: str, value, comment: str = "") -> str | None:
    """The 80-character image astropy gives a new card ``fits.Card(keyword, value, comment)``,
    or None where it would do more than format it (a long or HIERARCH keyword, a string or
    comment it must verify or continue, a card over 80 characters).

    The value is formatted by astropy's own value formatter; the rest is the layout of
    ``Card._format_image`` for a standard keyword (tests/test_fits_writer.py compares the
    bytes with astropy's writer).  ~3 us against ~50 us for a ``fits.Card``.
    """
    if not (0 < len(keyword) <= 8 and keyword == keyword.upper()
            and keyword.isascii() and keyword.isprintable()):
        return None
    if not isinstance(value, (bool, int, float, str)) or isinstance(value, str) and not (
            value.isascii() and value.isprintable()):
        return None
    if isinstance(value, float) and not math.isfinite(value):
        return None  # astropy refuses NaN and infinities: let it say so
    if comment and not (comment.isascii() and comment.isprintable()):
        return None
    text = f"{keyword:8}= {_format_value(value)}" + (f" / {comment}" if comment else "")
    return f"{text:80}" if len(text) <= 80 else None


def _fast_primary_text(frame: Frame) -> str | None:
    """:func:`_primary_text` from :func:`card_image` alone, or None (then astropy's cards)."""
    from .wcs import wcs_card_images

    wcs = wcs_card_images(frame.attitude_mid, frame.sensor, card_image)
    if wcs is None:
        return None
    new = [card_image(*card) for card in _frame_cards(frame)]
    keys = [c[:8].rstrip() for c in wcs + new if c is not None]
    if None in new or len(set(keys)) != len(keys):
        return None
    return "".join(wcs + new) + _fixed_text(_fixed_key(frame))


def _primary_text(frame: Frame) -> str:
    """The card images of :func:`primary_header` without building an astropy Header."""
    from .wcs import wcs_header

    fast = _fast_primary_text(frame)
    if fast is not None:
        return fast
    wcs = list(wcs_header(frame.attitude_mid, frame.sensor).cards)
    new = [fits.Card(*card) for card in _frame_cards(frame)]
    keys = [c.keyword for c in wcs]
    if len(set(keys)) != len(keys) or set(keys) & {c.keyword for c in new}:
        return "".join(c.image for c in primary_header(frame).cards)  # astropy merges them
    for card in wcs + new:
        # numbers and booleans astropy formats always pass its verification; strings may not
        if isinstance(card.value, str):
            card.verify("exception")
    return "".join(c.image for c in wcs + new) + _fixed_text(_fixed_key(frame))


def fits_hdulist(frame: Frame) -> fits.HDUList:
    """The HDUs of ``frame`` (see the module docstring), built by astropy.

    :func:`write_fits` writes the same bytes without it (the tests compare).
    """
    primary = fits.PrimaryHDU(data=np.ascontiguousarray(frame.pixels), header=primary_header(frame))
    truth = fits.BinTableHDU(data=np.asarray(frame.truth, dtype=TRUTH_DTYPE), name="TRUTH")
    att = fits.ImageHDU(data=frame.attitudes.astype(np.float64), name="ATTITUDE")
    return fits.HDUList([primary, truth, att])


def write_fits_astropy(frame: Frame, path: str | Path) -> None:
    """:func:`write_fits` through astropy's writer (the reference implementation)."""
    fits_hdulist(frame).writeto(path, overwrite=True, output_verify="exception", checksum=False)


def write_fits(frame: Frame, path: str | Path) -> None:
    """Write ``frame`` to ``path`` (overwriting).  Use an atomic wrapper for no partial files.

    The bytes are those of astropy's writer (:func:`write_fits_astropy`): the
    structural cards come from astropy once per image layout, the data are
    written as big-endian arrays padded to 2880-byte blocks.
    """
    pixels = np.ascontiguousarray(frame.pixels)
    truth = np.asarray(frame.truth, dtype=TRUTH_DTYPE)
    if pixels.dtype.kind not in "uif" or pixels.ndim != 2 or len(truth) == 0:
        write_fits_astropy(frame, path)
        return
    before, after = _primary_layout(pixels.dtype.str, pixels.shape)
    big = pixels.dtype.newbyteorder(">")
    if pixels.dtype.kind == "u":  # stored signed with BZERO = 2^(bits - 1), as astropy does
        # the flip of the top bit and the byte swap in one pass (one copy of the frame)
        flipped = np.empty(pixels.shape, big)
        np.bitwise_xor(pixels, pixels.dtype.type(1 << (8 * pixels.dtype.itemsize - 1)),
                       out=flipped)
        pixels = flipped
    else:
        pixels = pixels.astype(big, copy=False)
    head, naxis2_at, naxis2_comment = _truth_layout()
    naxis2 = fits.Card("NAXIS2", len(truth), naxis2_comment).image.encode("ascii")
    parts = [_header_block(before + _primary_text(frame) + after),
             *_data_block(pixels),
             head[:naxis2_at] + naxis2 + head[naxis2_at + 80:],
             *_data_block(truth.astype(TRUTH_DTYPE.newbyteorder(">"))),
             _attitude_header(),
             *_data_block(frame.attitudes.astype(">f8"))]
    with open(path, "wb") as fh:
        for part in parts:
            fh.write(part)


def _header_block(cards: str) -> bytes:
    text = cards + "END".ljust(80)
    return (text + " " * (-len(text) % 2880)).encode("ascii")


def _data_block(a: np.ndarray) -> tuple:
    """The array's bytes (a view, not a copy) and the zeros that pad them to 2880 bytes."""
    a = np.ascontiguousarray(a)
    return memoryview(a.reshape(-1).view(np.uint8)), bytes(-a.nbytes % 2880)


def _headers_of(hdus: list) -> list[str]:
    """The header text (cards, END excluded) astropy writes for each HDU of zero-valued data."""
    buf = io.BytesIO()
    fits.HDUList(hdus).writeto(buf, output_verify="exception", checksum=False)
    raw = buf.getvalue().decode("ascii", errors="replace")
    starts = [i for i in range(0, len(raw), 2880) if raw.startswith(("SIMPLE  =", "XTENSION="), i)]
    out = []
    for start in starts:
        end = start
        while raw[end:end + 80] != "END".ljust(80):
            end += 80
        out.append(raw[start:end])
    return out


@lru_cache(maxsize=8)
def _primary_layout(dtype: str, shape: tuple) -> tuple[str, str]:
    """Astropy's structural cards of a primary image: those before the header's own and after."""
    marker = fits.Card("XMARKERX", 0).image
    hdu = fits.PrimaryHDU(data=np.zeros(shape, dtype=dtype), header=fits.Header([("XMARKERX", 0)]))
    text = _headers_of([hdu, fits.ImageHDU(data=np.zeros(1))])[0]  # an extension: EXTEND = T
    at = text.index(marker)
    return text[:at], text[at + 80:]


@lru_cache(maxsize=1)
def _truth_layout() -> tuple[bytes, int, str]:
    """Astropy's TRUTH header block for one row, where its NAXIS2 card is and that card's comment."""
    hdus = [fits.PrimaryHDU(), fits.BinTableHDU(data=np.zeros(1, dtype=TRUTH_DTYPE), name="TRUTH")]
    text = _headers_of(hdus)[1]
    at = next(i for i in range(0, len(text), 80) if text[i:i + 8] == "NAXIS2  ")
    comment = fits.Card.fromstring(text[at:at + 80]).comment
    return _header_block(text), at, comment


@lru_cache(maxsize=1)
def _attitude_header() -> bytes:
    hdus = [fits.PrimaryHDU(), fits.ImageHDU(data=np.zeros((3, 3, 3)), name="ATTITUDE")]
    return _header_block(_headers_of(hdus)[1])


def _starts_like_fits(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.read(9) == b"SIMPLE  ="
    except OSError:
        return False


def read_frame(path: str | Path) -> Frame:
    """A :class:`Frame` from a FITS file written by :func:`write_fits`.

    Raises
    ------
    StarsmearError
        Unreadable file or a FITS file without the starsmear layout.
    """
    path = Path(path)
    with warnings.catch_warnings(record=True) as caught:  # astropy warns of truncation
        warnings.simplefilter("always")
        try:
            with fits.open(path, memmap=False) as hdul:
                hdr = hdul[0].header
                data = hdul[0].data
                pixels = np.asarray(data, dtype=data.dtype.newbyteorder("="))
                truth_hdu = hdul["TRUTH"]
                truth = np.zeros(len(truth_hdu.data), dtype=TRUTH_DTYPE)
                for name in TRUTH_DTYPE.names:
                    truth[name] = truth_hdu.data[name]
                att = np.array(hdul["ATTITUDE"].data, dtype=float)
            error = None
        except FileNotFoundError:
            raise StarsmearError(f"frame file not found: {path}") from None
        except IsADirectoryError:
            raise StarsmearError(f"frame file {path} is a folder") from None
        except (OSError, KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            error = exc
    truncated = any("truncated" in str(w.message).lower() for w in caught) or (
        error is not None and _starts_like_fits(path) and path.stat().st_size % 2880 != 0)
    if truncated:
        raise StarsmearError(f"{path} is truncated (an incomplete FITS file)")
    if error is not None:
        first = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise StarsmearError(f"{path} is not a starsmear frame: {first}")
    for w in caught:  # anything else astropy said goes to the log, not the terminal
        log.info("%s: %s", path, w.message)
    sensor_kw = {}
    motion_kw = {name: np.zeros(3) for name in _MOTION}
    for key, value in hdr.items():
        if key.startswith("SENSOR "):
            sensor_kw[key[7:].lower()] = value
        elif key.startswith("MOTION "):
            name, axis = key[7:].lower().rsplit("_", 1)
            motion_kw[name]["xyz".index(axis)] = value
    sensor = Sensor.from_mapping(sensor_kw)
    try:
        rate = np.radians([hdr["RATE_X"], hdr["RATE_Y"], hdr["RATE_Z"]])
        motion = AngularMotion(rate_rad_s=rate, **motion_kw)
        seed = int(hdr["SEED"])
        return Frame(pixels=pixels, truth=truth, attitude_start=att[0], attitude_mid=att[1],
                     attitude_end=att[2], sensor=sensor, epoch=str(hdr["DATE-OBS"]),
                     exposure_s=float(hdr["EXPTIME"]), motion=motion,
                     seed=None if seed < 0 else seed, ideal=bool(hdr.get("IDEAL", False)))
    except KeyError as exc:
        raise StarsmearError(f"{path}: missing header card {exc}") from None


def write_npz(frame: Frame, path: str | Path) -> None:
    """Write ``frame`` as a NumPy .npz (pixels, truth, attitudes, JSON metadata)."""
    meta = {"sensor": frame.sensor.to_mapping(), "epoch": frame.epoch,
            "exposure_s": frame.exposure_s, "seed": frame.seed, "ideal": frame.ideal,
            "motion": {k: getattr(frame.motion, k).tolist() for k in ("rate_rad_s",) + _MOTION}}
    with open(path, "wb") as fh:
        np.savez_compressed(fh, pixels=frame.pixels, truth=frame.truth,
                            attitudes=frame.attitudes, meta=np.array(json.dumps(meta)))


def read_npz(path: str | Path) -> Frame:
    """Inverse of :func:`write_npz`."""
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        att = z["attitudes"]
        return Frame(pixels=z["pixels"], truth=z["truth"].astype(TRUTH_DTYPE),
                     attitude_start=att[0], attitude_mid=att[1], attitude_end=att[2],
                     sensor=Sensor.from_mapping(meta["sensor"]), epoch=meta["epoch"],
                     exposure_s=meta["exposure_s"],
                     motion=AngularMotion(**{k: np.array(v) for k, v in meta["motion"].items()}),
                     seed=meta["seed"], ideal=meta["ideal"])
