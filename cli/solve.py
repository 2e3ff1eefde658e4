"""``starsmear solve``: lost in space from one image (a starsmear frame or any image)."""

from __future__ import annotations

import json
import math
import sys

import numpy as np

NAME = "solve"
HELP = ("lost in space: the attitude (and the body rate, up to sign) of one image alone; "
        "a starsmear FITS frame, any FITS, PNG or TIFF")


def add_arguments(p) -> None:
    p.add_argument("image", metavar="IMAGE", help="FITS, PNG or TIFF (8/16 bit; colour -> grey)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--sensor", metavar="SENSOR.toml", default=None,
                   help="the camera (default: a starsmear frame's own sensor)")
    g.add_argument("--fov-deg", type=float, default=None, metavar="F",
                   help="horizontal field of view (deg) of a pinhole camera of the image's size")
    p.add_argument("--exposure-ms", type=float, default=None, metavar="MS",
                   help="exposure, for the rate (default: the file's EXPTIME, else no rate)")
    p.add_argument("-o", "--output", metavar="SOLUTION.json", default=None,
                   help="also write the JSON object here")
    p.add_argument("--wcs", metavar="OUT.fits", default=None,
                   help="write the image with its solved TAN WCS (when solved)")


def _sensor(args, img):
    from dataclasses import replace

    from ..core import validate
    from ..core.errors import StarsmearError
    from ..sim.sensor import Sensor

    H, W = img.pixels.shape
    if args.sensor is not None:
        s = Sensor.from_toml(args.sensor)
    elif args.fov_deg is not None:
        validate.number("--fov-deg", args.fov_deg, minimum=1.0, maximum=60.0)
        pitch = Sensor().pixel_pitch_um
        f_mm = (W / 2.0) * pitch * 1e-3 / math.tan(math.radians(args.fov_deg) / 2.0)
        s = Sensor(width_px=W, height_px=H, pixel_pitch_um=pitch, focal_length_mm=f_mm)
    elif img.sensor is not None:
        s = img.sensor
    else:
        raise StarsmearError(f"{args.image} is not a starsmear frame: give --sensor FILE.toml "
                             "or --fov-deg F")
    if (s.width_px, s.height_px) != (W, H):
        if args.sensor is not None:
            raise StarsmearError(f"the sensor is {s.width_px} x {s.height_px} px, the image "
                                 f"{W} x {H}")
        s = replace(s, width_px=W, height_px=H)
    return s


def record(sol, sensor, *, exposure_known: bool, rate=None, attitude=None) -> dict:
    """The JSON object of a solution (CONTRACT: ``starsmear solve``).

    ``rate``: the refined rate (:func:`extract.rate.rate_from_solution`), else the
    blind streak field's; ``attitude``: the rolling shutter's skew-corrected one.
    """
    from ..extract.lis import sensor_fov_deg
    from ..sim.attitude import quaternion_from_attitude, radec_roll_from_attitude

    idt, sf = sol.ident, sol.field
    f = sensor.focal_length_px
    fov = [math.degrees(2 * math.atan(sensor.width_px / 2 / f)),
           math.degrees(2 * math.atan(sensor.height_px / 2 / f))]
    out: dict = {"solved": bool(idt.solved), "ra_deg": None, "dec_deg": None, "roll_deg": None,
                 "fov_deg": [round(v, 6) for v in fov],
                 "quaternion_icrs_to_sensor": None, "attitude_sigma_arcsec": None}
    C = idt.attitude if attitude is None else attitude
    if idt.solved:
        ra, dec, roll = radec_roll_from_attitude(C)
        sig = np.degrees(np.sqrt(np.clip(np.diag(idt.cov_rad2), 0, None))) * 3600.0
        q = quaternion_from_attitude(C)   # (x, y, z, w)
        out.update(ra_deg=round(math.degrees(ra) % 360.0, 8), dec_deg=round(math.degrees(dec), 8),
                   roll_deg=round(math.degrees(roll) % 360.0, 6),
                   quaternion_icrs_to_sensor=[round(float(v), 10) for v in q],
                   attitude_sigma_arcsec=[round(float(v), 3) for v in sig])
    rate_v = sig_rate = signed = None
    if exposure_known and rate is not None:
        rate_v = [round(float(v), 5) for v in np.degrees(rate.omega_rad_s)]
        sig_rate = [round(float(v), 5) for v in np.degrees(rate.sigma_rad_s)]
        signed = bool(rate.sign_resolved)
    elif exposure_known and sf.n_used:
        rate_v = [round(float(v), 5) for v in np.degrees(sf.omega_rad_s)]
        sig_rate = [round(float(v), 5) for v in np.degrees(sf.sigma_rad_s)]
        signed = False
    corners = np.array([[0, 0], [sensor.width_px - 1, 0], [0, sensor.height_px - 1],
                        [sensor.width_px - 1, sensor.height_px - 1]], float)
    field = sf.streak_at(sensor, corners[:, 0], corners[:, 1]) if sf.n_used else np.zeros((4, 2))
    out.update(
        rate_deg_s=rate_v, rate_sigma_deg_s=sig_rate, rate_sign_resolved=signed,
        streak_px=[round(float(v), 3) for v in sf.boresight_px],
        streak_field_px={"principal_point": [round(float(v), 3) for v in sf.boresight_px],
                         "corners_xy": corners.tolist(),
                         "corners": [[round(float(v), 3) for v in r] for r in field]},
        stars_detected=int(len(sol.detections)), stars_matched=int(len(idt.ids)),
        residual_arcsec=None if not idt.solved else round(float(idt.residual_arcsec), 3),
        p_false=float(f"{idt.p_false:.3g}"),
        t_solve_ms=round(sol.t_solve_s * 1e3, 3),
        pattern_fov_deg=round(sensor_fov_deg(sensor), 4),
        stars=[{"hip": int(h), "x": round(float(sol.detections["x"][i]), 3),
                "y": round(float(sol.detections["y"][i]), 3)}
               for h, i in zip(idt.ids, idt.det_index)],
    )
    if not idt.solved:
        out["reason"] = idt.reason
    return out


def _write_wcs(path, img, sensor, C) -> None:
    from astropy.io import fits

    from ..core.files import atomic_write
    from ..sim.wcs import wcs_header

    hdr = wcs_header(C, sensor)
    hdr["COMMENT"] = "WCS solved by starsmear solve (lost in space)"
    hdu = fits.PrimaryHDU(data=img.pixels, header=hdr)
    with atomic_write(path) as tmp:
        hdu.writeto(tmp, overwrite=True)


def run(args) -> int:
    from ..core import validate
    from ..core.files import check_output, write_text
    from ..extract.lis import catalog_positions, sensor_fov_deg, solve_image
    from ..extract.patterns import pattern_database
    from ..sim.images import read_image
    from .common import check_outputs_distinct

    if args.exposure_ms is not None:
        validate.number("--exposure-ms", args.exposure_ms, positive=True,
                        maximum=validate.MAX_EXPOSURE_MS)
    for path in (args.output, args.wcs):
        if path is not None:
            check_output(path)
    check_outputs_distinct(("IMAGE", args.image), ("-o", args.output), ("--wcs", args.wcs))
    img = read_image(args.image)
    sensor = _sensor(args, img)
    exp_s = args.exposure_ms * 1e-3 if args.exposure_ms is not None else img.exposure_s
    db = pattern_database(sensor_fov_deg(sensor))     # built once per FOV, then cached
    catalog_u = catalog_positions(img.epoch)
    sol = solve_image(img.pixels, sensor, exposure_s=exp_s or 1.0, db=db, catalog_u=catalog_u)
    rate = C_rs = None
    if exp_s is not None:  # the rate refined from the streaks, signed by a rolling shutter
        from ..extract.rate import rate_from_solution

        u = (catalog_u(sol.ident.ids) if catalog_u is not None and sol.solved
             and len(sol.ident.ids) else None)
        rate, C_rs = rate_from_solution(img.pixels, sol, sensor, exp_s, u_matched=u)
    rec = record(sol, sensor, exposure_known=exp_s is not None, rate=rate, attitude=C_rs)
    text = json.dumps(rec) + "\n"
    if args.output is not None:
        write_text(args.output, text)
    if sol.solved and args.wcs is not None:
        _write_wcs(args.wcs, img, sensor, sol.ident.attitude if C_rs is None else C_rs)
    sys.stdout.write(text)
    if not sol.solved:
        sys.stderr.write(f"starsmear: no solution: {sol.ident.reason}\n")
        return 1
    return 0
