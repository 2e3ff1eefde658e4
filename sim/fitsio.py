"""Frame files: FITS (CONTRACT.md layout) and .npz, with readers.

FITS layout:

* Primary HDU: the image (uint16 grey levels, or float32 electrons with
  ``IDEAL = T``); the TAN (+SIP) WCS of the mid-exposure attitude
  (:func:`sim.wcs.wcs_header`, 1-based CRPIX); ``DATE-OBS`` (mid-exposure),
  ``EXPTIME`` (s), ``RATE_X/Y/Z`` (deg/s), ``SEED``; the sensor as
  ``HIERARCH SENSOR <FIELD>`` cards and the motion's acceleration / jitter as
  ``HIERARCH MOTION <NAME>_<AXIS>`` cards (SI units, as in the dataclasses).
* Extension ``TRUTH``: binary table of :data:`sim.frame.TRUTH_DTYPE`
  (pixel columns 0-based, the project convention).
* Extension ``ATTITUDE``: (3, 3, 3) float64 image, the ICRS -> sensor
  matrices at start, mid and end of the exposure.
"""

from __future__ import annotations

import json
import logging
import warnings
from pathlib import Path

import numpy as np
from astropy.io import fits

from ..core.errors import StarsmearError
from .attitude import AngularMotion
from .frame import TRUTH_DTYPE, Frame
from .sensor import Sensor

__all__ = ["write_fits", "read_frame", "write_npz", "read_npz", "fits_hdulist"]

log = logging.getLogger(__name__)

_MOTION = ("accel_rad_s2", "jitter_amp_rad", "jitter_freq_hz", "jitter_phase_rad")


def fits_hdulist(frame: Frame) -> fits.HDUList:
    """The HDUs of ``frame`` (see the module docstring)."""
    from .wcs import wcs_header

    hdr = fits.Header()
    hdr.extend(wcs_header(frame.attitude_mid, frame.sensor), update=True)
    hdr["DATE-OBS"] = (frame.epoch, "mid-exposure, UTC")
    hdr["EXPTIME"] = (float(frame.exposure_s), "[s] exposure time")
    for axis, w in zip("XYZ", np.degrees(frame.motion.rate_rad_s)):
        hdr[f"RATE_{axis}"] = (float(np.round(w, 12)), f"[deg/s] body rate about sensor {axis.lower()}")
    hdr["SEED"] = (-1 if frame.seed is None else int(frame.seed), "noise seed (-1: none given)")
    hdr["IDEAL"] = (bool(frame.ideal), "expected electrons, no noise/quantisation")
    hdr["BUNIT"] = "electron" if frame.ideal else "adu"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fits.verify.VerifyWarning)
        for k, v in frame.sensor.to_mapping().items():
            hdr[f"HIERARCH SENSOR {k.upper()}"] = v
        for name in _MOTION:
            for axis, v in zip("XYZ", getattr(frame.motion, name)):
                hdr[f"HIERARCH MOTION {name.upper()}_{axis}"] = float(v)
    primary = fits.PrimaryHDU(data=np.ascontiguousarray(frame.pixels), header=hdr)
    truth = fits.BinTableHDU(data=np.asarray(frame.truth, dtype=TRUTH_DTYPE), name="TRUTH")
    att = fits.ImageHDU(data=frame.attitudes.astype(np.float64), name="ATTITUDE")
    return fits.HDUList([primary, truth, att])


def write_fits(frame: Frame, path: str | Path) -> None:
    """Write ``frame`` to ``path`` (overwriting).  Use an atomic wrapper for no partial files."""
    fits_hdulist(frame).writeto(path, overwrite=True, output_verify="exception", checksum=False)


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
