"""``starsmear catalog``: the guide stars on the detector, as CSV."""

from __future__ import annotations

import csv
import sys

import numpy as np

from ..core.conventions import DEFAULT_GUIDE_MAG_RANGE
from ..core.errors import StarsmearError
from .common import (
    add_pointing_arguments,
    check_output,
    check_pointing,
    finite_float,
    load_sensor,
)

NAME = "catalog"
HELP = "list the guide stars on the detector for a pointing (CSV: hip, ra_deg, dec_deg, vmag, x, y)"


def add_arguments(p) -> None:
    add_pointing_arguments(p)
    bright, faint = DEFAULT_GUIDE_MAG_RANGE
    p.add_argument("--mag-limit", type=float, default=faint, metavar="V",
                   help=f"faintest guide-star V magnitude (default {faint:g}, the paper's)")
    p.add_argument("--mag-bright", type=float, default=bright, metavar="V",
                   help=f"brightest guide-star V magnitude (default {bright:g}, the paper's)")
    p.add_argument("--catalog", default=None, metavar="FILE",
                   help="a user catalog (CSV or ECSV with ra, dec, vmag; see README) "
                        "instead of Hipparcos-2")
    p.add_argument("-o", "--output", default=None, metavar="FILE.csv",
                   help="write the CSV here instead of standard output")


def run(args) -> int:
    check_pointing(args)
    finite_float("--mag-limit", args.mag_limit)
    finite_float("--mag-bright", args.mag_bright)
    if args.mag_bright > args.mag_limit:
        raise StarsmearError(f"--mag-bright {args.mag_bright:g} is fainter than --mag-limit "
                             f"{args.mag_limit:g}: no star can be both")
    if args.output:
        check_output(args.output)
    from ..catalog.load import load_catalog
    from ..catalog.stars import julian_year_tt
    from ..core.conventions import DEFAULT_EPOCH
    from ..core.files import atomic_write
    from ..core.units import unit_to_radec
    from ..sim.attitude import attitude_from_radec_roll
    from ..sim.camera import project
    from ..sim.field import stars_in_field

    sensor = load_sensor(args.sensor)
    epoch = args.epoch or DEFAULT_EPOCH
    julian_year_tt(epoch)  # a malformed epoch is refused before the catalog is read
    cat = load_catalog(args.catalog)
    C = attitude_from_radec_roll(np.radians(args.ra), np.radians(args.dec), np.radians(args.roll))
    field = stars_in_field(cat, C, sensor, epoch=epoch, max_vmag=args.mag_limit, margin_px=0.0)
    x, y = project(sensor, field.u_icrs @ C.T)
    on = ((x >= -0.5) & (x < sensor.width_px - 0.5) & (y >= -0.5) & (y < sensor.height_px - 0.5)
          & (field.vmag >= args.mag_bright) & (field.vmag <= args.mag_limit))
    order = np.argsort(field.vmag[on], kind="stable")
    ra, dec = unit_to_radec(field.u_icrs[on][order])
    rows = zip(field.ids[on][order], np.degrees(ra), np.degrees(dec), field.vmag[on][order],
               x[on][order], y[on][order])

    def write(fh):
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["hip", "ra_deg", "dec_deg", "vmag", "x", "y"])
        for hip, r, d, v, xx, yy in rows:
            w.writerow([int(hip), f"{r:.8f}", f"{d:.8f}", f"{v:.3f}", f"{xx:.4f}", f"{yy:.4f}"])

    if args.output:
        with atomic_write(args.output) as tmp, open(tmp, "w", newline="") as fh:
            write(fh)
    else:
        write(sys.stdout)
    return 0
