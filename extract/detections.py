"""The one result type of every star-spot extractor: a structured array.

Every method returns one row per tracking window, in window order, with the
same fields (schema :data:`DETECTION_DTYPE`):

=========  =========  =====================================================
field      dtype      meaning
=========  =========  =====================================================
ok         bool       the method reports a star in this window
x, y       float64    mid-exposure centroid in *frame* pixels (CONTRACT
                      convention: 0-based, centres at integers, x = column);
                      NaN when not ok
flux       float64    signal above background in grey levels (DN) summed
                      over the pixels the method used (fitted total flux for
                      ``mlfit``); NaN when nothing was measured
peak       float64    highest grey level (DN, raw) among the pixels used
npix       int32      number of pixels used: component size (traditional),
                      Np of eq (13) (simple/complex), template support
                      (streak, mlfit)
snr        float64    detection significance where the method has one
                      (matched-filter SNR, fit flux / its sigma); NaN else
bkg        float64    background estimate (DN per pixel) the method used
flags      uint32     OR of the ``FLAG_*`` bits below
=========  =========  =====================================================
"""

from __future__ import annotations

import numpy as np

from ..core.errors import StarsmearError

__all__ = ["start_batch",
    "DETECTION_DTYPE",
    "FLAG_NOTHING",
    "FLAG_REJECTED",
    "FLAG_MULTIPLE",
    "FLAG_SATURATED",
    "FLAG_EDGE",
    "FLAG_FIT_FAILED",
    "FLAG_NAMES",
    "empty_detections",
]

DETECTION_DTYPE = np.dtype([
    ("ok", "?"),
    ("x", "f8"),
    ("y", "f8"),
    ("flux", "f8"),
    ("peak", "f8"),
    ("npix", "i4"),
    ("snr", "f8"),
    ("bkg", "f8"),
    ("flags", "u4"),
])

#: no candidate at all (no pixel above threshold / no component)
FLAG_NOTHING = np.uint32(1)
#: a candidate was found but rejected (false-star test eq 12-13, SNR test)
FLAG_REJECTED = np.uint32(2)
#: traditional: more than one connected component in the window
FLAG_MULTIPLE = np.uint32(4)
#: a pixel used for the centroid is at the ADC saturation level
FLAG_SATURATED = np.uint32(8)
#: the pixels used touch the window border (the streak may be cut)
FLAG_EDGE = np.uint32(16)
#: mlfit: the fit did not converge; x, y are the initial (streak) values
FLAG_FIT_FAILED = np.uint32(32)

FLAG_NAMES = {
    "nothing": FLAG_NOTHING,
    "rejected": FLAG_REJECTED,
    "multiple": FLAG_MULTIPLE,
    "saturated": FLAG_SATURATED,
    "edge": FLAG_EDGE,
    "fit_failed": FLAG_FIT_FAILED,
}


def start_batch(windows, origins) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate an extractor's input: (windows (n, N, N), origins (n, 2), empty result (n,))."""
    windows = np.asarray(windows)
    if windows.ndim != 3:
        raise StarsmearError("windows must be an (n, N, N) array")
    origins = np.asarray(origins).reshape(-1, 2)
    if len(origins) != len(windows):
        raise StarsmearError(f"{len(origins)} origins for {len(windows)} windows")
    return windows, origins, empty_detections(len(windows))


def empty_detections(n: int) -> np.ndarray:
    """``n`` rows of "none found": ok False, NaN numbers, npix 0, flags 0."""
    out = np.zeros(int(n), dtype=DETECTION_DTYPE)
    for name in ("x", "y", "flux", "peak", "snr", "bkg"):
        out[name] = np.nan
    return out
