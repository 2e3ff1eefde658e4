"""Run a peer plate solver on frames, in the peer's own virtual environment.

Not imported by starsmear: ``starsmear bench --sections lis`` runs it as a script with
the peer's Python (``--tetra3rs-python``, ``--cedar-python``), so that the peer's
dependencies (tetra3rs with numpy 2, cedar-solve with numpy 1) never meet the
project's.  Only numpy and the peer are imported here.

    PYTHON lis_peer_worker.py PEER FRAMES.npz OUT.json CACHE_DIR

FRAMES.npz holds ``images`` (n, H, W) uint16, ``fov_deg`` (horizontal), and our
detections per frame (``cx``, ``cy``, ``cf``: (n, m) with NaN padding, pixel centres
at integers, brightest first).  OUT.json gets one record per frame and mode
(``own``: the peer's own extractor; ``ours``: our detections): ``solved``, the
boresight ``ra_deg``/``dec_deg``, ``roll_deg`` (the peer's convention), the rotation
ICRS -> camera where the peer gives one, and the wall time of extraction + solve (ms).
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np


def _tetra3rs(images, fov, cx, cy, cf, cache):
    import tetra3rs

    path = os.path.join(cache, f"tetra3rs-{tetra3rs.__version__}-fov{fov:.4f}.bin")
    t0 = time.perf_counter()
    if os.path.exists(path):
        db = tetra3rs.SolverDatabase.load_from_file(path)
    else:
        db = tetra3rs.SolverDatabase.generate_from_gaia(max_fov_deg=fov * 1.05,
                                                         min_fov_deg=fov * 0.95)
        tmp = path + f".{os.getpid()}.tmp"
        db.save_to_file(tmp)
        os.replace(tmp, path)
    build_s = time.perf_counter() - t0
    H, W = images.shape[1:]
    out = []
    for k, img in enumerate(images):
        for mode in ("own", "ours"):
            t = time.perf_counter()
            if mode == "own":
                cents = tetra3rs.extract_centroids(img).centroids
            else:
                ok = np.isfinite(cx[k])
                # tetra3rs: origin at the image centre, +x right, +y down
                cents = np.stack([cx[k][ok] - (W - 1) / 2, cy[k][ok] - (H - 1) / 2, cf[k][ok]],
                                 axis=1)
            r = db.solve_from_centroids(cents, fov_estimate_deg=fov, image_width=W,
                                        image_height=H, fov_max_error_deg=fov * 0.02)
            dt = (time.perf_counter() - t) * 1e3
            rec = {"frame": k, "mode": mode, "solved": bool(r), "t_ms": dt,
                   "n_centroids": int(len(cents))}
            if r:
                rec.update(ra_deg=r.ra_deg, dec_deg=r.dec_deg, roll_deg=r.roll_deg,
                           C=np.asarray(r.rotation_matrix_icrs_to_camera).tolist(),
                           p=float(r.probability))
            else:
                rec["status"] = r.status
            out.append(rec)
    return out, build_s


def _cedar(images, fov, cx, cy, cf, cache):
    import tetra3

    t0 = time.perf_counter()
    t3 = tetra3.Tetra3("default_database")
    build_s = time.perf_counter() - t0
    H, W = images.shape[1:]
    out = []
    for k, img in enumerate(images):
        for mode in ("own", "ours"):
            t = time.perf_counter()
            if mode == "own":
                cents = tetra3.get_centroids_from_image(img.astype(np.float32))
            else:
                ok = np.isfinite(cx[k])
                # tetra3: (y, x) from the top-left corner of the first pixel (centre 0.5)
                cents = np.stack([cy[k][ok] + 0.5, cx[k][ok] + 0.5], axis=1)
            r = t3.solve_from_centroids(cents, (H, W), fov_estimate=fov,
                                        fov_max_error=fov * 0.02, solve_timeout=5000)
            dt = (time.perf_counter() - t) * 1e3
            rec = {"frame": k, "mode": mode, "solved": r.get("RA") is not None, "t_ms": dt,
                   "n_centroids": int(len(cents))}
            if rec["solved"]:
                rec.update(ra_deg=float(r["RA"]), dec_deg=float(r["Dec"]),
                           roll_deg=float(r["Roll"]), p=float(r.get("Prob") or np.nan))
            out.append(rec)
    return out, build_s


def main(argv: list[str]) -> int:
    peer, frames, out_path, cache = argv[1:5]
    os.makedirs(cache, exist_ok=True)
    z = np.load(frames)
    args = (z["images"], float(z["fov_deg"]), z["cx"], z["cy"], z["cf"], cache)
    recs, build_s = {"tetra3rs": _tetra3rs, "cedar": _cedar}[peer](*args)
    tmp = out_path + ".tmp"
    with open(tmp, "w") as fh:
        json.dump({"peer": peer, "build_s": build_s, "records": recs}, fh)
    os.replace(tmp, out_path)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
