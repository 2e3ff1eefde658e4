"""The pattern database of lost-in-space identification: four-star patterns for one FOV.

Built once from a catalog (Hipparcos-2 by default) for a field of view and
cached in the user cache directory like the catalog
(:func:`catalog.hipparcos.cache_dir`), written atomically; a later build for
the same catalog, FOV and parameters loads the cache.

**Pattern stars.**  The catalog is thinned to about ``pattern_stars`` stars
per cone of half the FOV's short side: a star is a pattern star when fewer
than that many brighter (V) stars lie within that cone around it (the local
brightest, so a region's brightest stars are pattern stars wherever the sky
is rich or poor).  The same rule with ``verify_stars`` gives the
verification stars that a candidate attitude must predict.

**Patterns.**  Every set of four pattern stars whose six separations are all
at most the FOV's short side (all four fit in the image at once).  A pattern
is stored as its four star indices; its six separations (rad), sorted, are
recomputed at load (the cache holds only the indices).  Lookup
(:meth:`PatternDatabase.candidates`) is a 2-D grid on the largest and the
second largest separation with cells of the tolerance: the 3 x 3 cells
around a query hold every pattern within the tolerance on those two, then
all six are compared.  The separations are absolute angles (not ratios): the
database answers only for its FOV's scale, so an image of another FOV (a
wrong ``--fov-deg``) finds no pattern.  A mirrored image has the same
separations, and is refused by the attitude fit (a reflection is no
rotation; :mod:`extract.identify`).
"""

from __future__ import annotations

import hashlib
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from ..catalog.hipparcos import cache_dir
from ..catalog.stars import StarTable
from ..core.conventions import DEFAULT_EPOCH
from ..core.errors import StarsmearError
from ..core.files import atomic_write

__all__ = ["PatternDatabase", "build_pattern_database", "load_pattern_database",
           "local_brightest", "pattern_database", "save_pattern_database"]

log = logging.getLogger(__name__)

_DB_VERSION = 1
#: the lookup grid has cells of this fraction of the largest separation; queries search
#: +-1 cell, so tolerances up to a cell (0.2 deg, 10 px of the default sensor, at 20 deg)
_CELL_FRACTION = 0.01


def _chord(angle_rad: float) -> float:
    return 2.0 * math.sin(angle_rad / 2.0)


def local_brightest(u: np.ndarray, vmag: np.ndarray, radius_rad: float, k: int) -> np.ndarray:
    """Indices of the stars with fewer than ``k`` brighter stars within ``radius_rad``.

    ``u`` (n, 3) unit vectors; ties in V are broken by index.  Returned in
    order of increasing V.
    """
    order = np.lexsort((np.arange(len(vmag)), vmag))
    # every pair within the cone once (i < j in brightness order): j has i brighter
    pairs = cKDTree(u[order]).query_pairs(_chord(radius_rad), output_type="ndarray")
    brighter = np.bincount(pairs.max(axis=1), minlength=len(order)) if len(pairs) else \
        np.zeros(len(order), np.int64)
    return order[brighter < k]


def _separations(u: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """The six separations (rad) of each pattern (m, 4) of unit vectors ``u``, sorted (m, 6)."""
    pairs = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
    D = np.arccos(np.clip(u @ u.T, -1.0, 1.0))          # every pair of the stars once
    q = np.asarray(quads, dtype=np.intp)
    d = np.empty((len(q), 6))
    for c, (i, j) in enumerate(pairs):
        d[:, c] = D[q[:, i], q[:, j]]
    d.sort(axis=1)
    return d


def _quads(u: np.ndarray, max_sep_rad: float) -> np.ndarray:
    """All sets of four of ``u`` (n, 3) with every separation <= ``max_sep_rad`` (m, 4)."""
    tree = cKDTree(u)
    n = len(u)
    adj = [np.zeros(0, np.int64)] * n
    for i, lst in enumerate(tree.query_ball_point(u, _chord(max_sep_rad))):
        a = np.asarray(lst, dtype=np.int64)
        adj[i] = np.sort(a[a > i])
    out = []
    for i in range(n):
        nb = adj[i]
        m = len(nb)
        if m < 3:
            continue
        d = u[nb] @ u[nb].T
        A = d >= math.cos(max_sep_rad)
        A &= np.triu(np.ones((m, m), bool), 1)
        pj, pk = np.nonzero(A)                      # j < k, both neighbours of i and of each other
        if not len(pj):
            continue
        both = A[pj] & A[pk]                        # l > k adjacent to both
        ip, lq = np.nonzero(both)
        q = np.empty((len(ip), 4), np.int64)
        q[:, 0] = i
        q[:, 1] = nb[pj[ip]]
        q[:, 2] = nb[pk[ip]]
        q[:, 3] = nb[lq]
        out.append(q)
    return np.concatenate(out) if out else np.zeros((0, 4), np.int64)


@dataclass(frozen=True, kw_only=True, eq=False)
class PatternDatabase:
    """Four-star patterns of one FOV, with the verification stars.

    Attributes
    ----------
    fov_deg : float
        Short-side FOV the database was built for (deg).
    max_sep_rad : float
        Largest separation within a pattern (rad): the FOV's short side.
    ids, u : (n,) int64, (n, 3)
        Pattern stars: catalog ids and ICRS unit vectors at ``epoch``.
    quads : (m, 4) int32
        The patterns, indices into the pattern stars.
    seps : (m, 6) float64
        Their separations (rad), ascending.
    verify_ids, verify_u, verify_vmag : the verification stars.
    epoch : str
        The catalog epoch of the unit vectors (ISO UTC).
    build_s : float
        Wall time of the build (s; of the cached build when loaded).
    """

    fov_deg: float
    max_sep_rad: float
    ids: np.ndarray
    u: np.ndarray
    quads: np.ndarray
    seps: np.ndarray
    verify_ids: np.ndarray
    verify_u: np.ndarray
    verify_vmag: np.ndarray
    epoch: str
    build_s: float
    params: tuple

    def __post_init__(self) -> None:
        cw = self.max_sep_rad * _CELL_FRACTION
        nb = int(math.ceil(1.0 / _CELL_FRACTION)) + 2
        c6 = np.minimum((self.seps[:, 5] / cw).astype(np.int64), nb - 1)
        c5 = np.minimum((self.seps[:, 4] / cw).astype(np.int64), nb - 1)
        cell = c6 * nb + c5
        order = np.argsort(cell)
        starts = np.searchsorted(cell[order], np.arange(nb * nb + 1))
        for name, val in (("_nb", nb), ("_cell", cw), ("_order", order), ("_starts", starts),
                          ("_seps_by_cell", np.ascontiguousarray(self.seps[order])),
                          ("_vtree", cKDTree(self.verify_u)),
                          ("_vsort", np.argsort(self.verify_ids, kind="stable")),
                          ("_psort", np.argsort(self.ids, kind="stable"))):
            object.__setattr__(self, name, val)

    def __len__(self) -> int:
        return len(self.quads)

    def candidates(self, seps: np.ndarray, tol_rad: float) -> np.ndarray:
        """Indices of the patterns whose six sorted separations are within ``tol_rad`` of
        ``seps`` (6,) (rad, ascending), each."""
        if tol_rad > self._cell:
            raise StarsmearError(f"pattern tolerance {tol_rad:g} rad exceeds the grid cell")
        return _cell_candidates(self._seps_by_cell, self._order, self._starts, self._nb,
                                int(seps[5] / self._cell), int(seps[4] / self._cell),
                                np.asarray(seps, dtype=float), float(tol_rad))

    def unit_vectors(self, ids) -> np.ndarray:
        """ICRS unit vectors (k, 3) of catalog ``ids``: the verification stars', else the
        pattern stars' (each id must be one of them)."""
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        out = np.empty((len(ids), 3))
        found = np.zeros(len(ids), bool)
        # the pattern stars first, so that a verification star's own vector wins
        for sort, cat_ids, u in ((self._psort, self.ids, self.u),
                                 (self._vsort, self.verify_ids, self.verify_u)):
            if not len(sort):
                continue
            rows = sort[np.minimum(np.searchsorted(cat_ids, ids, sorter=sort), len(sort) - 1)]
            hit = cat_ids[rows] == ids
            out[hit] = u[rows[hit]]
            found |= hit
        if not np.all(found):
            raise StarsmearError(f"catalog id {int(ids[~found][0])} is not in the database")
        return out

    def verification_stars(self, boresight: np.ndarray, radius_rad: float) -> np.ndarray:
        """Indices of the verification stars within ``radius_rad`` of ``boresight`` (ICRS)."""
        return np.asarray(self._vtree.query_ball_point(boresight, _chord(radius_rad)),
                          dtype=np.int64)


@njit(cache=True)
def _cell_candidates(seps, order, starts, nb, i6, i5, q, tol):
    """Compiled, for :meth:`PatternDatabase.candidates`: the patterns of the 3 x 3 cells
    about (i6, i5) of the (largest, second largest separation) grid, in cell order, whose
    six separations are each within ``tol`` of ``q``; ``seps`` in cell order (``order``),
    so that the scan reads memory in order."""
    out = np.empty(64, np.int64)
    n = 0
    lo, hi = max(0, i5 - 1), min(nb - 1, i5 + 1)
    for a in range(i6 - 1, i6 + 2):
        if a < 0 or a >= nb or hi < lo:
            continue
        for t in range(starts[a * nb + lo], starts[a * nb + hi + 1]):
            ok = True
            for k in range(6):
                if not abs(seps[t, 5 - k] - q[5 - k]) <= tol:
                    ok = False
                    break
            if ok:
                if n == out.shape[0]:
                    grown = np.empty(2 * n, np.int64)
                    grown[:n] = out
                    out = grown
                out[n] = order[t]
                n += 1
    return out[:n].copy()


def build_pattern_database(catalog: StarTable, fov_deg: float, *, pattern_stars: int = 10,
                           verify_stars: int = 60, epoch: str = DEFAULT_EPOCH,
                           max_vmag: float = 9.0) -> PatternDatabase:
    """Build the database of a FOV (short side, deg) from ``catalog`` (no cache)."""
    if not 2.0 <= fov_deg <= 60.0:
        raise StarsmearError(f"pattern database: FOV {fov_deg:g} deg is outside 2-60 deg")
    t0 = time.perf_counter()
    good = np.flatnonzero(np.isfinite(catalog.vmag) & (catalog.vmag <= max_vmag))
    u_all = catalog.unit_vectors_at(epoch, good)
    v_all = catalog.vmag[good]
    fov = math.radians(fov_deg)
    # the candidate pool: about 4x the verification stars' density of the brightest (V), enough
    # for the local-brightest rule, and no more (its cost grows with the pool's density)
    cone = (1.0 - math.cos(fov / 2.0)) / 2.0
    n_pool = min(len(good), int(4 * max(pattern_stars, verify_stars) / cone))
    pool = np.argsort(v_all, kind="stable")[:n_pool]
    ps = pool[local_brightest(u_all[pool], v_all[pool], fov / 2.0, pattern_stars)]
    vs = pool[local_brightest(u_all[pool], v_all[pool], fov / 2.0, verify_stars)]
    quads = _quads(u_all[ps], fov)
    u = u_all[ps]
    db = PatternDatabase(
        fov_deg=float(fov_deg), max_sep_rad=fov, ids=catalog.ids[good][ps].astype(np.int64),
        u=u, quads=quads.astype(np.int32), seps=_separations(u, quads),
        verify_ids=catalog.ids[good][vs].astype(np.int64), verify_u=u_all[vs],
        verify_vmag=v_all[vs], epoch=epoch, build_s=time.perf_counter() - t0,
        params=(pattern_stars, verify_stars, max_vmag))
    log.info("pattern database for %.3g deg: %d pattern stars, %d patterns, %d verification "
             "stars, built in %.1f s", fov_deg, len(ps), len(quads), len(vs), db.build_s)
    return db


def _catalog_key(catalog: StarTable) -> str:
    """A digest of the catalog's content (ids, positions, magnitudes), computed once per
    table (it is frozen) and kept on it, like its KD-tree: every memoised lookup needs it."""
    key = catalog.__dict__.get("_pattern_key")
    if key is None:
        h = hashlib.sha1()
        for a in (catalog.ids, catalog.ra_rad, catalog.dec_rad, catalog.vmag):
            h.update(np.ascontiguousarray(a).tobytes())
        key = h.hexdigest()[:12]
        object.__setattr__(catalog, "_pattern_key", key)
    return key


def _cache_path(catalog: StarTable, fov_deg: float, params: tuple, epoch: str) -> Path:
    key = _catalog_key(catalog)
    p = "-".join(f"{x:g}" for x in params)
    return cache_dir() / f"patterns-v{_DB_VERSION}-{key}-fov{fov_deg:.4f}-{p}-{epoch[:10]}.npz"


def load_pattern_database(path: str | Path) -> PatternDatabase:
    """A database written by :func:`save_pattern_database`."""
    try:
        with np.load(path, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
        u = a["u"]
        quads = a["quads"].astype(np.int32)
        if quads.ndim != 2 or quads.shape[1] != 4 or (len(quads) and quads.max() >= len(u)):
            raise ValueError("bad pattern table")
        return PatternDatabase(
            fov_deg=float(a["fov_deg"]), max_sep_rad=float(a["max_sep_rad"]),
            ids=a["ids"], u=u, quads=quads, seps=_separations(u, quads.astype(np.int64)),
            verify_ids=a["verify_ids"], verify_u=a["verify_u"], verify_vmag=a["verify_vmag"],
            epoch=str(a["epoch"]), build_s=float(a["build_s"]),
            params=tuple(float(x) for x in a["params"]))
    except (OSError, ValueError, KeyError) as exc:
        raise StarsmearError(f"pattern database {path} is unreadable: {exc}") from None


def save_pattern_database(db: PatternDatabase, path: str | Path) -> None:
    """Write ``db`` atomically (``.npz``; the separations are recomputed at load)."""
    with atomic_write(Path(path), suffix=".npz.tmp") as tmp, open(tmp, "wb") as fh:
        np.savez(fh, fov_deg=db.fov_deg, max_sep_rad=db.max_sep_rad, ids=db.ids, u=db.u,
                 quads=db.quads.astype(np.int16 if len(db.u) < 32768 else np.int32),
                 verify_ids=db.verify_ids, verify_u=db.verify_u, verify_vmag=db.verify_vmag,
                 epoch=db.epoch, build_s=db.build_s, params=np.asarray(db.params, float))


_MEMO: dict = {}


def pattern_database(fov_deg: float, *, catalog: StarTable | None = None,
                     use_cache: bool = True, **params) -> PatternDatabase:
    """The database of a FOV (short side, deg): memoised, else the disk cache, else built.

    ``params`` are those of :func:`build_pattern_database`.  The FOV is rounded to
    1e-4 deg for the cache key.
    """
    if catalog is None:
        from ..catalog.load import load_catalog
        catalog = load_catalog()
    fov_deg = round(float(fov_deg), 4)
    epoch = params.pop("epoch", DEFAULT_EPOCH)
    p = (params.get("pattern_stars", 10), params.get("verify_stars", 60),
         params.get("max_vmag", 9.0))
    path = _cache_path(catalog, fov_deg, p, epoch)     # keyed by the catalog's content
    key = (str(path), use_cache)
    if key in _MEMO:
        return _MEMO[key]
    db = None
    if use_cache and path.exists():
        try:
            db = load_pattern_database(path)
        except StarsmearError:
            log.warning("pattern database cache %s unreadable; rebuilding", path)
    if db is None:
        db = build_pattern_database(catalog, fov_deg, pattern_stars=p[0], verify_stars=p[1],
                                    max_vmag=p[2], epoch=epoch)
        if use_cache:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                save_pattern_database(db, path)
            except (OSError, StarsmearError) as exc:
                log.warning("cannot write pattern database cache %s: %s", path, exc)
    _MEMO[key] = db
    return db
