"""A FITS TAN world coordinate system of an attitude, with SIP distortion terms.

For a pinhole camera the gnomonic (TAN) projection is exact: the sensor's
normalised coordinates (sx/sz, sy/sz) are linear in the standard coordinates
(xi, eta) of the tangent point, so the CD matrix carries focal length and
roll.  With Brown-Conrady distortion, SIP polynomials (forward A/B and
inverse AP/BP) are fitted by least squares to the exact model on a grid over
the detector; :func:`make_wcs` reports the fit residual.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from astropy.io import fits
from astropy.wcs import WCS, WCSHDO_P14, Sip, WCSHDO_all

from ..core.units import unit_to_radec
from .camera import distort, undistort
from .sensor import Sensor

__all__ = ["make_wcs", "wcs_header", "wcs_card_images", "SipFit"]


@dataclass(frozen=True)
class SipFit:
    """Worst residuals (pixels) of the SIP fit on a dense grid over the detector."""

    order: int
    forward_max_px: float
    inverse_max_px: float


def _cd_matrix(C: np.ndarray, sensor: Sensor) -> tuple[np.ndarray, float, float]:
    ra, dec = unit_to_radec(C[2])
    ra, dec = float(ra), float(dec)
    east = np.array([-np.sin(ra), np.cos(ra), 0.0])
    north = np.array([-np.sin(dec) * np.cos(ra), -np.sin(dec) * np.sin(ra), np.cos(dec)])
    # a direction b + u x_hat + v y_hat (normalised coordinates u, v) has standard
    # coordinates xi = u (x_hat . east) + v (y_hat . east), eta likewise with north
    m = np.array([[C[0] @ east, C[1] @ east], [C[0] @ north, C[1] @ north]])
    return np.degrees(m) / sensor.focal_length_px, np.degrees(ra), np.degrees(dec)


def _poly_terms(u, v, order):
    terms, powers = [], []
    for p in range(order + 1):
        for q in range(order + 1 - p):
            if p + q >= 2:  # SIP polynomials start at second order
                terms.append(u ** p * v ** q)
                powers.append((p, q))
    return np.stack(terms, axis=-1), powers


def _fit_sip(sensor: Sensor, order: int):
    f = sensor.focal_length_px
    gx, gy = np.meshgrid(np.linspace(-0.5, sensor.width_px - 0.5, 41),
                         np.linspace(-0.5, sensor.height_px - 0.5, 41))
    u = (gx - sensor.cx_px).ravel()  # pixel offsets from the reference pixel
    v = (gy - sensor.cy_px).ravel()
    un, vn = undistort(sensor, u / f, v / f)
    U, V = un * f, vn * f  # ideal (undistorted) offsets
    scale = max(sensor.width_px, sensor.height_px)
    Mf, powers = _poly_terms(u / scale, v / scale, order)
    a = np.linalg.lstsq(Mf, U - u, rcond=None)[0]
    b = np.linalg.lstsq(Mf, V - v, rcond=None)[0]
    Mi, _ = _poly_terms(U / scale, V / scale, order)
    ap = np.linalg.lstsq(Mi, u - U, rcond=None)[0]
    bp = np.linalg.lstsq(Mi, v - V, rcond=None)[0]
    A = np.zeros((order + 1, order + 1))
    B, AP, BP = A.copy(), A.copy(), A.copy()
    for k, (p, q) in enumerate(powers):
        s = scale ** -(p + q)  # undo the coordinate scaling of the fit
        A[p, q], B[p, q], AP[p, q], BP[p, q] = a[k] * s, b[k] * s, ap[k] * s, bp[k] * s
    return A, B, AP, BP


def _sip_residual(sensor: Sensor, A, B, AP, BP, order) -> SipFit:
    f = sensor.focal_length_px
    gx, gy = np.meshgrid(np.linspace(-0.5, sensor.width_px - 0.5, 97),
                         np.linspace(-0.5, sensor.height_px - 0.5, 97))
    u = (gx - sensor.cx_px).ravel()
    v = (gy - sensor.cy_px).ravel()

    def poly(M, x, y):
        return sum(M[p, q] * x ** p * y ** q for p in range(order + 1)
                   for q in range(order + 1) if M[p, q] != 0.0)

    un, vn = undistort(sensor, u / f, v / f)
    fwd = np.hypot(u + poly(A, u, v) - un * f, v + poly(B, u, v) - vn * f).max()
    ud, vd = distort(sensor, un, vn)
    U, V = un * f, vn * f
    inv = np.hypot(U + poly(AP, U, V) - ud * f, V + poly(BP, U, V) - vd * f).max()
    return SipFit(order=order, forward_max_px=float(fwd), inverse_max_px=float(inv))


def make_wcs(C_mid: np.ndarray, sensor: Sensor, *, sip_order: int = 5) -> tuple[WCS, SipFit | None]:
    """The TAN (+SIP) WCS of attitude ``C_mid`` (ICRS -> sensor) for ``sensor``.

    Returns
    -------
    wcs : astropy.wcs.WCS
        Pixel coordinates are FITS 1-based: CRPIX = principal point + 1.
    sip : SipFit or None
        Fit residuals when the sensor has distortion.
    """
    cd, ra0, dec0 = _cd_matrix(np.asarray(C_mid, dtype=float), sensor)
    w = WCS(naxis=2)
    w.wcs.crpix = [sensor.cx_px + 1.0, sensor.cy_px + 1.0]
    w.wcs.crval = [ra0, dec0]
    w.wcs.cd = cd
    w.wcs.radesys = "ICRS"
    # The CD matrix maps onto (east, north) at CRVAL, i.e. the native pole of the TAN
    # projection at native longitude 180 deg.  That is WCSLIB's default LONPOLE only while
    # CRVAL2 < 90: at dec = +90 exactly it would pick 0 and rotate the sky by 180 deg.
    w.wcs.lonpole = 180.0
    w.pixel_shape = (sensor.width_px, sensor.height_px)
    fit = None
    if sensor.has_distortion:
        A, B, AP, BP = _fit_sip(sensor, sip_order)
        w.wcs.ctype = ["RA---TAN-SIP", "DEC--TAN-SIP"]
        w.sip = Sip(A, B, AP, BP, w.wcs.crpix)
        fit = _sip_residual(sensor, A, B, AP, BP, sip_order)
    else:
        w.wcs.ctype = ["RA---TAN", "DEC--TAN"]
    w.wcs.set()
    return w, fit


#: WCSLIB writes PCi_j + CDELTi; the contract (and most star-tracker tools) want CDi_j.
_NOT_WRITTEN = ("PC1_1", "PC1_2", "PC2_1", "PC2_2", "CDELT1", "CDELT2")
_CD_COMMENT = "[deg/px] linear transformation"


def wcs_header(C_mid: np.ndarray, sensor: Sensor) -> fits.Header:
    """FITS header cards of :func:`make_wcs` (with the SIP residual as a comment)."""
    w, fit = make_wcs(C_mid, sensor)
    hdr = w.to_header(relax=True)
    for key in _NOT_WRITTEN:
        hdr.remove(key, ignore_missing=True)
    for i in range(2):
        for j in range(2):
            hdr[f"CD{i + 1}_{j + 1}"] = (float(w.wcs.cd[i, j]), _CD_COMMENT)
    if fit is not None:
        hdr["SIPRESF"] = (fit.forward_max_px, "[px] max SIP forward fit residual")
        hdr["SIPRESI"] = (fit.inverse_max_px, "[px] max SIP inverse fit residual")
    return hdr


def wcs_card_images(C_mid: np.ndarray, sensor: Sensor, card_image) -> list[str] | None:
    """The card images of :func:`wcs_header` as astropy writes them, without a Header.

    WCSLIB's own records (``Wcsprm.to_header``) less those :meth:`WCS.to_header` drops
    (blank, ``COMMENT``) and :data:`_NOT_WRITTEN`, then the CD cards formatted by
    ``card_image(keyword, value, comment)`` (:func:`sim.fitsio.card_image`).  None for a
    sensor with distortion (astropy adds the SIP cards) or where ``card_image`` declines;
    the caller then takes :func:`wcs_header`.  The FITS writer's tests compare the bytes.
    """
    if sensor.has_distortion:
        return None
    w, _ = make_wcs(C_mid, sensor)
    text = w.wcs.to_header(WCSHDO_P14 | WCSHDO_all)  # the flags of WCS.to_header(relax=True)
    drop = {"", "COMMENT", *_NOT_WRITTEN}
    cards = [text[i:i + 80] for i in range(0, len(text), 80)]
    cards = [c for c in cards if c[:8].rstrip() not in drop]
    for i in range(2):
        for j in range(2):
            cards.append(card_image(f"CD{i + 1}_{j + 1}", float(w.wcs.cd[i, j]), _CD_COMMENT))
    return None if None in cards else cards
