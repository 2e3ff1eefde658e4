"""``starsmear extract``: run an extractor in the tracking windows of a rendered frame."""

from __future__ import annotations

import csv

import numpy as np

NAME = "extract"


def _help() -> str:
    from ..extract.registry import METHODS

    return ("extract star centroids in the tracking windows (one per guide star) of a FITS "
            f"frame; methods: {', '.join(METHODS)}")


HELP = "extract star centroids in the tracking windows of a FITS frame (one row per guide star)"


def add_arguments(p) -> None:
    from ..extract.registry import METHODS

    p.description = _help()
    p.add_argument("frame", metavar="FRAME.fits", help="a frame written by `starsmear render`")
    p.add_argument("--method", required=True, choices=list(METHODS), metavar="NAME",
                   help=f"extraction method: {', '.join(METHODS)}")
    p.add_argument("--window-px", type=int, default=None, metavar="N",
                   help="window size N (default: the policy of extract.tracking, growing with "
                        "the expected streak length)")
    p.add_argument("--windows", choices=("truth", "predicted"), default="predicted",
                   help="centre windows on the predicted (default) or true positions")
    p.add_argument("--frame-interval-ms", type=float, default=100.0, metavar="MS",
                   help="time since the previous frame, for the prediction (default 100)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the prediction errors (attitude, gyro); default 0")
    p.add_argument("-o", "--output", required=True, metavar="DETECTIONS.csv")


COLUMNS = ["hip", "x", "y", "ok", "window_opened", "x_true", "y_true", "window_x0", "window_y0",
           "window_px", "flux", "peak", "npix", "flags"]


def run(args) -> int:
    from ..core import validate
    from ..core.errors import StarsmearError
    from ..core.files import atomic_write
    from ..extract.tracking import TrackingConfig
    from ..pipeline import stages as st
    from ..pipeline.frame import FrameData
    from ..sim.fitsio import read_frame
    from .common import check_output, check_seed, finite_float

    finite_float("--frame-interval-ms", args.frame_interval_ms, positive=True,
                 maximum=validate.MAX_INTERVAL_MS)
    if args.window_px is not None and args.window_px < 3:
        raise StarsmearError("--window-px must be at least 3")
    check_seed(args.seed)
    check_output(args.output)
    pipe = st.Pipeline([st.GuideFromTruth(),
                        st.Track(TrackingConfig(window_px=args.window_px), mode=args.windows),
                        st.CutWindows(), st.Extract([args.method])])
    frame = read_frame(args.frame)
    side = min(frame.sensor.width_px, frame.sensor.height_px)
    if args.window_px is not None and args.window_px > side:
        raise StarsmearError(f"--window-px {args.window_px} is larger than the frame "
                             f"({frame.sensor.width_px} x {frame.sensor.height_px} px)")
    if frame.ideal:
        raise StarsmearError(f"{args.frame} is an --ideal frame (expected electrons); "
                             "extract works on quantised frames")
    out = pipe.run(FrameData(sensor=frame.sensor, rng=np.random.default_rng(args.seed),
                             frame=frame, frame_interval_s=args.frame_interval_ms * 1e-3))
    guide, plan, det = frame.guide, out.plan, out.extractions[0].detections
    row_of = {int(k): i for i, k in enumerate(plan.star_index)}
    with atomic_write(args.output) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(COLUMNS)
        for gi, g in enumerate(guide):
            i = row_of.get(gi)
            if i is None:  # the window would leave the detector: not opened
                w.writerow([int(g["HIP"]), "", "", 0, 0, f"{g['X']:.4f}", f"{g['Y']:.4f}",
                            "", "", plan.window_px, "", "", 0, ""])
                continue
            d = det[i]
            ok = bool(d["ok"])
            w.writerow([int(g["HIP"]), f"{d['x']:.4f}" if ok else "", f"{d['y']:.4f}" if ok else "",
                        int(ok), 1, f"{g['X']:.4f}", f"{g['Y']:.4f}", int(plan.origins[i, 0]),
                        int(plan.origins[i, 1]), plan.window_px,
                        f"{d['flux']:.2f}" if np.isfinite(d["flux"]) else "",
                        f"{d['peak']:.2f}" if np.isfinite(d["peak"]) else "", int(d["npix"]),
                        int(d["flags"])])
    return 0
