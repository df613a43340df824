"""Memory estimates of every path a problem takes, derived from what each one allocates.

Each function returns the bytes a step needs *on top of* what the process already holds (its
peak increment), from the shapes alone (m measurements, n unknowns, float64 = 8 bytes):

==================  ======================================================================
step                what it allocates at its peak
==================  ======================================================================
build               the dense LTM, which becomes A (8 m n), plus the larger of the
                    simulation's fine-grid chunk (:func:`forward.simulate.scratch_bytes`)
                    and the finiteness check's boolean mask (m n); plus the compiled
                    kernels and buffers of the first build (``BUILD_OVERHEAD``)
export              a 16 MiB write buffer per array (numpy streams arrays into the zip)
load                the arrays as declared in the file (A read once, in place) plus one
                    boolean mask of A's size for the finiteness check
gram                the scaled twin A_hat (8 m n) and Q = A_hat^T A_hat + lam D^2 (8 n^2)
admm                the scaled twin if not held, and the larger of A^T A (8 n^2,
                    factorised in place by pivoted Cholesky and shrunk to its first r
                    columns; with Q held, Q is copied instead) and the factor with its
                    r x r matrices (8 n r + 24 r^2, r = ``ADMM_RANK_FRACTION`` min(m, n));
                    ``factor="lowrank-panels"`` never forms A^T A
clarabel            A_hat and Q if not held, the upper triangle of 2Q as CSC
                    (12 n (n+1) / 2: values and int32 row indices) and Clarabel's KKT
                    system and its LDL factor (``CLARABEL_KKT`` x 8 n^2, measured)
reference           Clarabel (n <= CLARABEL_MAX_N), admm (only its r x r matrices when an
                    earlier admm run left its factor), or the polish (Q, its reduced
                    Hessian: (f + f^2) 8 n^2 for a fraction f of free directions, and the
                    certificate's extended-precision block), whichever is largest
other backends      A_hat and Q if not held (the quadratic form every one of them uses),
                    plus ``OTHER_EXTRA`` x 8 n^2
==================  ======================================================================

The commands add these up: ``solve`` = build (or load) + the larger of the backend and the
reference (the backend's own workspace is freed before the reference starts; A_hat and Q stay
cached on the problem), ``export-problem`` = build + export. Checked against measured peak
RSS (``experiments/bench_memory.py``, ``tests/test_memory.py``): within 25% on 16 x 16 to
48 x 48 glossy-close grids (results/memory.md).
"""

from __future__ import annotations

import math

import forward
from forward.memory import format_bytes, require_memory

F64 = 8
MiB = 2 ** 20
#: the first LTM build in a process: numba's compiled kernels loaded from the cache, the
#: kernel's thread buffers (measured 30-45 MB on a 16 x 16 grid)
BUILD_OVERHEAD = 40 * MiB
#: imported solver libraries and small buffers of one backend run (measured, MB)
BACKEND_OVERHEAD = {"clarabel": 20 * MiB, "admm": 20 * MiB}
DEFAULT_OVERHEAD = 30 * MiB
#: Clarabel's KKT matrix and LDL factor of a dense P, in units of 8 n^2 (measured)
CLARABEL_KKT = 7.0
#: the polish's free directions as a fraction of n (measured 0.48 on glossy-close 24 x 24,
#: linear, noise 1e-3): its Z^T Q (n_free x n) then H (n_free^2) take (f + f^2) 8 n^2
POLISH_FREE_FRACTION = 0.5
#: the certificate's block of A in extended precision (operator.EXTENDED_BLOCK long doubles)
#: and its products (:mod:`polnlos_opt.problem.certificate`)
CERTIFICATE_BYTES = 40 * MiB
#: the rank of admm's factor of A^T A as a fraction of min(m, n) (measured on glossy-close
#: linear problems, noise 1e-3: 1899 of 2700 at 30 x 30, 3160 of 6912 at 48 x 48)
ADMM_RANK_FRACTION = 0.6
#: further n x n workspace of the backends without an entry here, in units of 8 n^2
OTHER_EXTRA = 1.0
#: Clarabel is not run above this many unknowns (:data:`polnlos_opt.bench.reference.CLARABEL_MAX_N`)
CLARABEL_MAX_N = 6000


def problem_shape(scene: forward.Scene, model: str) -> tuple[int, int]:
    """(m, n) of the dense A of ``scene`` under ``model``."""
    n_in, n_out = forward.model_shape(scene, model)
    return scene.camera.n_patches * n_out, scene.monitor.n_pixels * n_in


def build_bytes(scene: forward.Scene, model: str, subdivide: int = 2,
                data: str = "physics") -> int:
    """Peak increment of :func:`polnlos_opt.problem.assemble.make_problem` (module table)."""
    from forward.simulate import scratch_bytes

    m, n = problem_shape(scene, model)
    n_out = forward.model_shape(scene, model)[1]
    sim = scratch_bytes(scene, n_out, subdivide) if data == "physics" else 0
    return F64 * m * n + max(sim, m * n) + BUILD_OVERHEAD


def export_bytes(m: int, n: int) -> int:
    """Peak increment of :func:`polnlos_opt.problem.io.save_problem` (a .npz: streamed)."""
    return 16 * MiB + F64 * (m + 3 * n)


def load_bytes(array_bytes: int, a_entries: int) -> int:
    """Peak increment of :func:`polnlos_opt.problem.io.load_problem`: the arrays as declared
    (``array_bytes``) and one boolean mask of A's ``a_entries``."""
    return array_bytes + a_entries + 8 * MiB


def gram_bytes(m: int, n: int, *, held: dict | None = None) -> int:
    """Peak increment of forming ``Problem.scaled.gram``: A_hat and Q unless held."""
    held = held or {}
    return (0 if held.get("scaled") else F64 * m * n) + (0 if held.get("gram") else F64 * n * n)


def admm_rank(m: int, n: int) -> int:
    """The rank r the estimates assume for admm's factor of A^T A: ``ADMM_RANK_FRACTION``
    of min(m, n) (admm checks the real one before it allocates what depends on it)."""
    return int(math.ceil(ADMM_RANK_FRACTION * min(m, n)))


def admm_solver_bytes(n: int, r: int) -> int:
    """admm's factor F (n x r) and its r x r matrices (two group Grams, C factorised and
    inverted in place), bytes."""
    return F64 * (n * r + 3 * r * r)


def backend_bytes(backend: str, m: int, n: int, *, held: dict | None = None,
                  factor: str | None = None) -> int:
    """Peak increment of one run of ``backend`` on a dense (m, n) problem; ``held`` says what
    the problem already holds ({"scaled": bool, "gram": bool}, default nothing); ``factor``
    is admm's factorisation (default "lowrank")."""
    held = held or {}
    scaled = 0 if held.get("scaled") else F64 * m * n
    q = F64 * n * n
    gram = gram_bytes(m, n, held=held)
    if backend == "admm":
        r = admm_rank(m, n)
        if factor in (None, "lowrank", "lowrank-panels") and m < n:
            # a wide A (a compressed problem's S_k V_k^T): F = A^T is the factor, a view of
            # A_hat; only the r x r matrices (r = m) are allocated, no n x n array
            return scaled + admm_solver_bytes(0, m) + BACKEND_OVERHEAD["admm"]
        if factor in (None, "lowrank"):  # A^T A factorised in place; Q is not formed
            work = max(q, admm_solver_bytes(n, r))
            return scaled + work + BACKEND_OVERHEAD["admm"]
        if factor == "lowrank-panels":  # no n x n array: the factor and one panel
            panel = F64 * 256 * (m + 2 * n)
            return scaled + admm_solver_bytes(n, r) + panel + BACKEND_OVERHEAD["admm"]
        work = {"chol": q, "eig": 2 * q}.get(factor, q + 2 * F64 * n * r + F64 * r * r)
        return gram + work + BACKEND_OVERHEAD["admm"]
    if backend == "clarabel":
        return gram + 12 * n * (n + 1) // 2 + int(CLARABEL_KKT * q) + BACKEND_OVERHEAD["clarabel"]
    return gram + int(OTHER_EXTRA * q) + DEFAULT_OVERHEAD


def reference_bytes(m: int, n: int, *, held: dict | None = None) -> int:
    """Peak increment of :func:`polnlos_opt.bench.reference.certified_reference`; ``held``
    as for :func:`backend_bytes`, plus "admm_factor": admm's factor of A^T A cached on the
    problem by an earlier admm run (the reference's admm then allocates only its r x r
    matrices)."""
    held = held or {}
    f = POLISH_FREE_FRACTION
    polish = gram_bytes(m, n, held=held) + int((f + f * f) * F64 * n * n) + CERTIFICATE_BYTES
    r = admm_rank(m, n)
    admm_run = (3 * F64 * r * r + BACKEND_OVERHEAD["admm"] if held.get("admm_factor")
                else backend_bytes("admm", m, n, held=held))
    runs = [admm_run, polish]
    if n <= CLARABEL_MAX_N:
        runs.append(backend_bytes("clarabel", m, n, held=held))
    return max(runs)


def solve_bytes(m: int, n: int, backend: str, *, reference: bool = True) -> int:
    """Peak increment of ``polnlos solve`` once A is built or loaded: the backend's run, then
    the reference on top of what the run leaves cached on the problem (A_hat; Q unless the
    backend is admm, which factors A^T A without keeping Q)."""
    run = backend_bytes(backend, m, n)
    if not reference:
        return run
    after = {"scaled": True, "gram": backend != "admm", "admm_factor": backend == "admm"}
    kept = F64 * m * n + (F64 * n * n if after["gram"] else 0)
    return max(run, kept + reference_bytes(m, n, held=after))


def check_solve_memory(m: int, n: int, backend: str, *, build: int = 0, reference: bool = True,
                       field: str = "problem") -> int:
    """Refuse (InsufficientMemoryError naming ``field``) a solve that would not fit: ``build``
    (bytes still to be allocated for A) plus :func:`solve_bytes`. Returns the estimate."""
    need = build + solve_bytes(m, n, backend, reference=reference)
    require_memory(need, f"building it ({format_bytes(build)}) and solving it with {backend}"
                         f"{' and the certified reference' if reference else ''} (A {m} x {n}: "
                         f"{format_bytes(F64 * m * n)}, Q {format_bytes(F64 * n * n)})", field)
    return need


def problem_memory(scene: forward.Scene, model: str, backend: str | None = None, *,
                   reference: bool = False, subdivide: int = 2, data: str = "physics") -> dict:
    """Bytes a problem of ``scene`` and ``model`` needs at its peak (the estimates above):
    building it, then (``backend`` given) solving it with ``backend`` (and the certified
    reference); ``backend`` None is the export path, which never forms the quadratic form."""
    m, n = problem_shape(scene, model)
    build = build_bytes(scene, model, subdivide, data)
    after = export_bytes(m, n) if backend is None else solve_bytes(m, n, backend,
                                                                   reference=reference)
    return {"m": m, "n": n, "ltm_bytes": 8 * m * n, "gram_bytes": 8 * n * n,
            "build_bytes": build, "after_bytes": after,
            "total_bytes": 8 * m * n + max(build - 8 * m * n, after)}


def check_problem_memory(scene: forward.Scene, model: str, backend: str | None = None, *,
                         reference: bool = False, subdivide: int = 2,
                         data: str = "physics") -> None:
    """Refuse (:class:`forward.memory.InsufficientMemoryError`, with the estimate and the
    available memory) a problem that would not fit in memory, before building anything:
    :func:`problem_memory` of the path (build only for ``backend`` None)."""
    est = problem_memory(scene, model, backend, reference=reference, subdivide=subdivide,
                         data=data)
    then = ("" if backend is None else f", then solving it with {backend}"
            + (" and its certified reference" if reference else ""))
    require_memory(est["total_bytes"],
                   f"its {model} problem (A {est['m']} x {est['n']}: {format_bytes(est['ltm_bytes'])}"
                   f"; building it{then}, the {est['n']} x {est['n']} quadratic form being "
                   f"{format_bytes(est['gram_bytes'])})",
                   f"scene {scene.name!r} (monitor.rows x monitor.cols, camera.patches)")
