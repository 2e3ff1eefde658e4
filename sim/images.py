"""Read any image for lost-in-space solving: a starsmear frame, any FITS, PNG or TIFF.

:func:`read_image` returns the grey image (2-D, [y, x]) and what the file says
about it: a starsmear frame's sensor, exposure (``EXPTIME``) and epoch
(``DATE-OBS``); any FITS its ``EXPTIME``/``EXPOSURE`` and ``DATE-OBS`` where
present.  PNG and TIFF of 8 or 16 bits are read with OpenCV, unchanged; colour
(3 or 4 channels) becomes grey as the mean of the colour channels (alpha
dropped), kept in float32 so that no level is lost.  Anything else -- an empty
or unreadable file, a truncated one, a text file named ``.png``, a 1-D or 1 x 1
image, all NaN -- is a :class:`core.errors.StarsmearError` with one line.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import StarsmearError
from .sensor import Sensor

__all__ = ["ImageFile", "read_image", "MIN_SIDE_PX"]

log = logging.getLogger(__name__)

#: the smallest image side that can hold a star field (px)
MIN_SIDE_PX = 16


@dataclass(frozen=True, kw_only=True, eq=False)
class ImageFile:
    """An image and what its file says.

    pixels : (H, W) uint16 or float32
    sensor : the starsmear sensor of a starsmear frame, else None
    exposure_s, epoch : from the header where present, else None
    kind : "starsmear", "fits", "png" or "tiff"
    truth : a starsmear frame's TRUTH table, else None
    """

    pixels: np.ndarray
    sensor: Sensor | None
    exposure_s: float | None
    epoch: str | None
    kind: str
    truth: np.ndarray | None = None


def _grey(a: np.ndarray, path: Path) -> np.ndarray:
    if a.ndim == 3 and a.shape[2] in (3, 4):
        a = a[:, :, :3].astype(np.float32).mean(axis=2)
    elif a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim != 2:
        raise StarsmearError(f"{path}: not a 2-D image (shape {a.shape})")
    if min(a.shape) < MIN_SIDE_PX:
        raise StarsmearError(f"{path}: the image is {a.shape[1]} x {a.shape[0]} px, too small "
                             f"for a star field (at least {MIN_SIDE_PX} px a side)")
    if a.dtype == np.uint16:
        return np.ascontiguousarray(a)
    f = np.asarray(a, dtype=np.float32)
    if not np.isfinite(f).any():
        raise StarsmearError(f"{path}: the image has no finite pixel")
    if not np.isfinite(f).all():
        f = np.where(np.isfinite(f), f, np.float32(np.nanmedian(f)))
    return np.ascontiguousarray(f)


def _read_fits(path: Path) -> ImageFile:
    from astropy.io import fits

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            with fits.open(path, memmap=False) as hdul:
                hdu = next((h for h in hdul if getattr(h, "data", None) is not None
                            and getattr(h.data, "ndim", 0) >= 2 and h.is_image), None)
                if hdu is None:
                    raise StarsmearError(f"{path}: the FITS file holds no image")
                data = np.asarray(hdu.data)
                hdr = hdul[0].header.copy()
                hdr.extend(hdu.header, unique=True)
                names = [h.name for h in hdul]
        except StarsmearError:
            raise
        except (OSError, ValueError, TypeError, IndexError, KeyError) as exc:
            raise StarsmearError(f"{path} is not a readable FITS file: "
                                 f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
                                 ) from None
    if any("truncated" in str(w.message).lower() for w in caught):
        raise StarsmearError(f"{path} is truncated (an incomplete FITS file)")
    while data.ndim > 2 and data.shape[0] == 1:
        data = data[0]
    if data.ndim == 3 and data.shape[0] in (3, 4):   # colour planes first in FITS
        data = np.moveaxis(data, 0, -1)
    data = data.astype(data.dtype.newbyteorder("="))
    pixels = _grey(data, path)
    exp = next((float(hdr[k]) for k in ("EXPTIME", "EXPOSURE") if k in hdr
                and isinstance(hdr[k], int | float)), None)
    epoch = str(hdr["DATE-OBS"]) if "DATE-OBS" in hdr else None
    if any(k.startswith("SENSOR ") for k in hdr.keys()) and "TRUTH" in names:
        from .fitsio import read_frame

        fr = read_frame(path)
        return ImageFile(pixels=fr.pixels, sensor=fr.sensor, exposure_s=fr.exposure_s,
                         epoch=fr.epoch, kind="starsmear", truth=fr.truth)
    return ImageFile(pixels=pixels, sensor=None, exposure_s=exp, epoch=epoch, kind="fits")


def _read_raster(path: Path, kind: str) -> ImageFile:
    import cv2

    try:   # libtiff's and libpng's complaints would be more lines on the terminal
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    except AttributeError:  # pragma: no cover - older OpenCV
        pass
    raw = path.read_bytes()
    if not raw:
        raise StarsmearError(f"{path} is empty")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)
    if a is None or a.size == 0:
        raise StarsmearError(f"{path} is not a readable {kind.upper()} image (or is truncated)")
    if a.dtype not in (np.uint8, np.uint16):
        a = a.astype(np.float32)
    if kind == "tiff":
        _check_tiff(path, raw, a)
    if a.ndim == 3 and a.shape[2] >= 3:
        a = a[:, :, [2, 1, 0] + ([3] if a.shape[2] == 4 else [])]   # BGR -> RGB (for the mean)
    return ImageFile(pixels=_grey(a, path), sensor=None, exposure_s=None, epoch=None, kind=kind)


def _check_tiff(path: Path, raw: bytes, a: np.ndarray) -> None:
    """OpenCV decodes a truncated TIFF's strips that are there: refuse a short file."""
    need = a.size * a.dtype.itemsize
    if len(raw) < need // 2 and not _compressed_tiff(raw):
        raise StarsmearError(f"{path} is truncated (an incomplete TIFF file)")


def _compressed_tiff(raw: bytes) -> bool:
    """Whether the first IFD of a TIFF names a compression other than none (1)."""
    import struct

    if len(raw) < 8 or raw[:2] not in (b"II", b"MM"):
        return False
    e = "<" if raw[:2] == b"II" else ">"
    try:
        off = struct.unpack(e + "I", raw[4:8])[0]
        n = struct.unpack(e + "H", raw[off:off + 2])[0]
        for i in range(n):
            tag, typ, cnt, val = struct.unpack(e + "HHII", raw[off + 2 + 12 * i: off + 14 + 12 * i])
            if tag == 259:
                v = val & 0xFFFF if e == "<" else val >> 16
                return v != 1
    except struct.error:
        return False
    return False


def read_image(path: str | Path) -> ImageFile:
    """Read an image file (see the module docstring)."""
    path = Path(path)
    if not path.exists():
        raise StarsmearError(f"image file not found: {path}")
    if path.is_dir():
        raise StarsmearError(f"image file {path} is a folder")
    try:
        with open(path, "rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise StarsmearError(f"cannot read {path}: {exc.strerror or exc}") from None
    if not head:
        raise StarsmearError(f"{path} is empty")
    if head.startswith(b"SIMPLE  ="):
        return _read_fits(path)
    if head.startswith(b"\x89PNG"):
        return _read_raster(path, "png")
    if head[:4] in (b"II*\x00", b"MM\x00*"):
        return _read_raster(path, "tiff")
    suffix = path.suffix.lower()
    kind = {".png": "PNG", ".tif": "TIFF", ".tiff": "TIFF", ".fits": "FITS", ".fit": "FITS",
            ".fts": "FITS"}.get(suffix)
    raise StarsmearError(f"{path} is not a {kind} image" if kind else
                         f"{path}: unknown image format (FITS, PNG or TIFF)")
