"""Structure and conditioning report of an LTM.

Definitions (the thesis's "63% sparse vs 100% dense" claim is checked against these):

* An entry counts as zero when ``|a| <= zero_tol * max|A|`` (relative tolerance, default
  1e-12); ``exact_nonzero_fraction`` uses ``a != 0``.
* ``nonzero_fraction``: nonzero entries / all entries of A.
* ``block_nonzero_fraction``: an ``n_out x n_in`` table, the fraction of (patch, pixel)
  blocks whose entry (i, j) is nonzero; ``block_mean_nonzero_fraction`` is its mean.
* ``active_nonzero_fraction`` (needs the true image): nonzero entries of A restricted to the
  columns of pixels that the true image lights (s0 > 0), divided by all entries of A. With
  black level 0 the black pixels' columns are inactive; with black level > 0 every column is.
* Singular spectrum of A (LAPACK gesdd on the dense matrix); ``effective_rank[tol]`` counts
  singular values > tol * sigma_max; ``condition_number`` = sigma_max / sigma_min (inf when
  sigma_min is 0 in floating point).
* ``unobservable_components``: unknown Stokes components whose columns are zero (at the zero
  tolerance) in every row the camera measures.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from .ltm import LTM
from .regrid import regridded_scene
from .threads import factorisation_threads

COMPONENT_NAMES = ("s0", "s1", "s2", "s3")
RANK_TOLS = (1e-3, 1e-6, 1e-9, 1e-12)


def structure_report(ltm: LTM, x_true: np.ndarray | None = None, *, zero_tol: float = 1e-12,
                     rank_tols=RANK_TOLS, spectrum: bool = True,
                     max_spectrum_entries: int = 60_000_000) -> dict:
    """Sparsity, block structure, spectrum and observability of ``ltm`` (JSON-serialisable).

    ``x_true`` (n_pixels * n_in,) enables the active-part fractions. The spectrum is skipped
    (reported as ``None`` with the reason) when A has more than ``max_spectrum_entries``.
    """
    A = ltm.dense()
    m, n = A.shape
    amax = float(np.abs(A).max()) if A.size else 0.0
    thr = zero_tol * amax
    nz = np.abs(A) > thr
    blocks = nz.reshape(ltm.n_patches, ltm.n_out, ltm.n_pixels, ltm.n_in)
    block_frac = blocks.mean(axis=(0, 2))
    rep = {
        "model": ltm.model,
        "frames": ltm.frames,
        "shape": [m, n],
        "dtype": str(A.dtype),
        "zero_tol": zero_tol,
        "zero_tol_meaning": "|a| <= zero_tol * max|A| counts as zero",
        "max_abs_entry": amax,
        "nonzero_fraction": float(nz.mean()),
        "exact_nonzero_fraction": float((A != 0).mean()),
        "block_shape": [ltm.n_out, ltm.n_in],
        "block_nonzero_fraction": block_frac.round(6).tolist(),
        "block_mean_nonzero_fraction": float(block_frac.mean()),
        "zero_block_fraction": float((~blocks.any(axis=(1, 3))).mean()),
        "build_seconds": ltm.build_seconds,
    }
    if sp.issparse(ltm.matrix):
        rep["stored_fraction"] = ltm.matrix.nnz / (m * n)
    if x_true is not None:
        x_true = np.asarray(x_true, float)
        if x_true.shape != (n,):
            raise ValueError(f"x_true: expected shape ({n},), got {x_true.shape}")
        lit = x_true[0::ltm.n_in] > 0
        cols = np.repeat(lit, ltm.n_in)
        rep["active_column_fraction"] = float(cols.mean())
        rep["active_nonzero_fraction"] = float(nz[:, cols].sum() / nz.size)
    measured = ltm.info.get("measured_components", ltm.n_out)
    rows = np.zeros(ltm.n_out, bool)
    rows[:min(measured, ltm.n_out)] = True
    rowmask = np.tile(rows, ltm.n_patches)
    col_norm = []
    unobservable = []
    if ltm.n_in > 1:
        for j in range(ltm.n_in):
            norm_j = float(np.linalg.norm(A[rowmask][:, j::ltm.n_in]))
            col_norm.append(norm_j)
            if norm_j <= thr:
                unobservable.append(COMPONENT_NAMES[j])
    rep["measured_components"] = int(measured)
    rep["component_column_norms"] = col_norm
    rep["unobservable_components"] = unobservable
    if spectrum and A.size <= max_spectrum_entries:
        with factorisation_threads():  # LAPACK SVD: slower with 2 threads (forward.threads)
            sv = sla.svdvals(A[rowmask].astype(np.float64), check_finite=False)
        smax = float(sv[0]) if sv.size else 0.0
        smin = float(sv[-1]) if sv.size else 0.0
        rep["singular_values"] = sv.tolist()
        rep["sigma_max"] = smax
        rep["sigma_min"] = smin
        rep["condition_number"] = smax / smin if smin > 0 else float("inf")
        rep["effective_rank"] = {f"{t:g}": int((sv > t * smax).sum()) for t in rank_tols}
        rep["n_unknowns"] = n
    else:
        rep["singular_values"] = None
        rep["condition_number"] = None
        rep["effective_rank"] = None
        rep["spectrum_skipped"] = ("spectrum not requested" if not spectrum else
                                   f"A has {A.size} entries > max_spectrum_entries")
    return rep


def format_report(rep: dict) -> str:
    """Human-readable summary of :func:`structure_report`."""
    lines = [
        f"LTM model {rep['model']} (frames {rep['frames']}), shape {rep['shape'][0]} x "
        f"{rep['shape'][1]}, {rep['dtype']}, built in {rep['build_seconds']:.3f} s",
        f"  nonzero fraction        {rep['nonzero_fraction']:.4f}  (zero: {rep['zero_tol_meaning']},"
        f" zero_tol={rep['zero_tol']:g}; exact zeros: {rep['exact_nonzero_fraction']:.4f})",
        f"  block nonzero fraction  {rep['block_mean_nonzero_fraction']:.4f} mean over the "
        f"{rep['block_shape'][0]}x{rep['block_shape'][1]} block entries; all-zero blocks "
        f"{rep['zero_block_fraction']:.4f}",
    ]
    bf = np.asarray(rep["block_nonzero_fraction"])
    for i, row in enumerate(bf):
        lines.append("    " + " ".join(f"{v:5.2f}" for v in row))
    if "active_nonzero_fraction" in rep:
        lines.append(f"  active part             {rep['active_nonzero_fraction']:.4f} of all entries "
                     f"(lit columns {rep['active_column_fraction']:.4f})")
    if rep.get("effective_rank"):
        ranks = ", ".join(f"{k}: {v}" for k, v in rep["effective_rank"].items())
        lines.append(f"  sigma_max {rep['sigma_max']:.3e}, sigma_min {rep['sigma_min']:.3e}, "
                     f"condition number {rep['condition_number']:.3e}")
        lines.append(f"  effective rank of {rep['n_unknowns']} unknowns at tol x sigma_max: {ranks}")
    elif rep.get("spectrum_skipped"):
        lines.append(f"  spectrum skipped: {rep['spectrum_skipped']}")
    unobs = rep["unobservable_components"]
    lines.append(f"  camera measures {rep['measured_components']} component(s); unobservable: "
                 f"{', '.join(unobs) if unobs else 'none'}")
    return "\n".join(lines)


# --- information against the monitor grid (compressed LTMs, never dense) -------------------
#: tolerances (x sigma_1) of the effective-rank-against-grid table
GRID_RANK_TOLS = (1e-2, 1e-3, 1e-4)


def rank_against_grid(scene, model: str, grids, *, rank_tols=GRID_RANK_TOLS,
                      sketch_size: int = 2000, frames: str = "exact", seed: int = 0) -> list[dict]:
    """Effective rank (singular values above tol x sigma_1) of the scene's LTM at each
    monitor grid N x N in ``grids`` (:func:`~forward.regrid.regridded_scene`), from the
    compressed LTM's
    sketch (:func:`forward.compress.compress_ltm`, single pass; A never stored). A count equal
    to the sketch size is a lower bound (``resolved`` False): raise ``sketch_size``. A count
    that stops growing with N is the number of pixels' worth of information the wall carries."""
    from .compress import compress_ltm

    out = []
    for N in grids:
        s = regridded_scene(scene, int(N))
        c = compress_ltm(s, model, sketch_size=sketch_size, frames=frames, seed=seed,
                         rank_tol=min(rank_tols))
        sv = c.sketch_singular_values
        counts = {f"{t:g}": int(np.count_nonzero(sv > t * sv[0])) for t in rank_tols}
        out.append({"grid": [int(N), int(N)], "patches": list(s.camera.patches),
                    "m": c.shape[0], "n": c.shape[1], "sketch_size": int(sv.size),
                    "effective_rank": counts,
                    "resolved": {k: v < sv.size for k, v in counts.items()},
                    "sigma_max": float(sv[0]), "error_bound_relative": c.error_bound / float(sv[0]),
                    "seconds": c.info["total_seconds"]})
    return out


def format_rank_against_grid(rows: list[dict]) -> str:
    """The table of :func:`rank_against_grid`, one line per grid ('>=' marks a lower bound)."""
    if not rows:
        return ""
    tols = list(rows[0]["effective_rank"])
    lines = ["effective rank against the monitor grid (singular values > tol x sigma_1; "
             "compressed LTM sketch)",
             f"  {'grid':>9s} {'patches':>9s} {'unknowns':>9s} " + " ".join(f"{t:>9s}" for t in tols)
             + "   seconds"]
    for r in rows:
        cells = " ".join(f"{('>=' if not r['resolved'][t] else '') + str(r['effective_rank'][t]):>9s}"
                         for t in tols)
        lines.append(f"  {r['grid'][0]:>4d} x {r['grid'][1]:<3d} {r['patches'][0]:>4d} x "
                     f"{r['patches'][1]:<3d} {r['n']:>9d} {cells}   {r['seconds']:.1f}")
    return "\n".join(lines)
