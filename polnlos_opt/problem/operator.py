"""The data operator A (m, n) of a problem behind one interface, whatever its storage.

Three kinds (:attr:`DataOperator.kind`):

* ``"dense"``: a numpy array (the LTM as a matrix; m >= n on the default scenes);
* ``"sparse"``: a scipy sparse matrix (the polarised LTM of a glossy wall, a whitened problem);
* ``"compressed"``: the dense, wide k x n factor S_k V_k^T of a compressed LTM
  U_k S_k V_k^T (:mod:`forward.compress`; its problem carries ``meta["compression"]`` and
  the least-squares offset, :mod:`.core`).

Every consumer that once asked "sparse? wide?" asks the operator instead: :meth:`matvec`
A x, :meth:`rmatvec` A^T r, :meth:`matmat` A X as a dense array, :meth:`gram` A^T A (n, n)
dense, :meth:`gram_eigen` its eigenpairs (a wide A through the k x k A A^T, never n x n),
:meth:`row_scaled` diag(w) A in the same storage, :meth:`norm_estimate` ||A||_2,
:attr:`nbytes` the memory it holds, :meth:`dense` the (m, n) array and
:meth:`row_blocks` row blocks in extended precision (the certificate's exact products).
The adjoint of every kind is held by PyLops-style dot tests (``tests/test_operator.py``):
v^T (A u) = (A^T v)^T u to rounding.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from forward.threads import factorisation_threads

KINDS = ("dense", "sparse", "compressed")
#: entries of a dense A converted to extended precision at a time (one block of rows)
EXTENDED_BLOCK = 2 ** 21


def spectral_norm(A) -> float:
    """||A||_2 by Lanczos (ARPACK svds, k = 1, fixed start vector: deterministic), rel. tol 1e-12.

    A few dozen products with A and A^T instead of a full SVD; dense SVD for tiny matrices.
    """
    if min(A.shape) <= 2:
        return float(np.linalg.norm(A.toarray() if sp.issparse(A) else A, 2))
    v0 = np.ones(min(A.shape))
    with factorisation_threads():  # measured 1.36x slower with 2 threads (forward.threads)
        return float(spla.svds(A, k=1, v0=v0, tol=1e-12, return_singular_vectors=False)[0])


class DataOperator:
    """A (m, n) of one :data:`KINDS`; ``matrix`` is the stored array or sparse matrix itself
    (no copy). ``compressed`` marks a dense A as a compressed problem's S_k V_k^T (a sparse A
    is "sparse" whatever its problem says: its storage decides every branch)."""

    def __init__(self, A, *, compressed: bool = False):
        if sp.issparse(A):
            self.kind = "sparse"
        elif isinstance(A, np.ndarray) and A.ndim == 2:
            self.kind = "compressed" if compressed else "dense"
        else:
            raise TypeError(f"A: expected a 2-D numpy array or scipy sparse matrix, got "
                            f"{type(A).__name__}")
        self.matrix = A

    def __repr__(self) -> str:
        return f"DataOperator({self.kind}, {self.m} x {self.n}, {self.nbytes / 1e6:.3g} MB)"

    @property
    def shape(self) -> tuple[int, int]:
        return self.matrix.shape

    @property
    def m(self) -> int:
        return self.matrix.shape[0]

    @property
    def n(self) -> int:
        return self.matrix.shape[1]

    @property
    def sparse(self) -> bool:
        return self.kind == "sparse"

    @property
    def wide(self) -> bool:
        """Fewer rows than columns (a compressed factor): A A^T is the small Gram."""
        return self.m < self.n

    @property
    def wide_dense(self) -> bool:
        """A dense wide A (a compressed factor S_k V_k^T): A^T itself is an exact factor of
        A^T A (admm factorises nothing and forms no n x n array)."""
        return not self.sparse and self.wide

    @property
    def nbytes(self) -> int:
        """Bytes the stored A holds (a sparse matrix: its data and index arrays)."""
        A = self.matrix
        if self.sparse:
            A = A.tocsr() if A.format not in ("csr", "csc") else A
            return int(A.data.nbytes + A.indices.nbytes + A.indptr.nbytes)
        return int(A.nbytes)

    def matvec(self, x) -> np.ndarray:
        """A x, (m,)."""
        return np.asarray(self.matrix @ x).ravel()

    def rmatvec(self, r) -> np.ndarray:
        """A^T r, (n,)."""
        return np.asarray(self.matrix.T @ r).ravel()

    def matmat(self, X) -> np.ndarray:
        """A X as a dense (m, k) array (X dense or sparse, (n, k))."""
        out = self.matrix @ X
        return out.toarray() if sp.issparse(out) else np.asarray(out)

    def dense(self) -> np.ndarray:
        """A as a dense (m, n) array (the stored array itself when it is dense)."""
        return self.matrix.toarray() if self.sparse else np.asarray(self.matrix)

    def gram(self) -> np.ndarray:
        """A^T A, a new dense (n, n) array (the product's own result, no second copy)."""
        return DataOperator(self.matrix.T).matmat(self.matrix)

    def gram_eigen(self, floor: float) -> tuple[np.ndarray, np.ndarray]:
        """(V (n, k), s (k,)) of A^T A = V diag(s) V^T, eigenvalues <= ``floor`` dropped.

        A wide A (r x n, r < n: a compressed problem's S_k V_k^T) never forms the n x n Gram:
        A A^T = W diag(s) W^T (r x r) gives V = A^T W diag(s)^(-1/2), O(r^2 n) time and
        O(r n) memory."""
        if self.wide:
            A = self.dense().astype(float, copy=False)
            s, W = np.linalg.eigh(A @ A.T)
            keep = s > floor
            V = (A.T @ W[:, keep]) / np.sqrt(s[keep])
            return np.ascontiguousarray(V), s[keep]
        s, V = np.linalg.eigh(self.gram())
        keep = s > floor
        return np.ascontiguousarray(V[:, keep]), s[keep]

    def row_scaled(self, w):
        """diag(w) A in A's storage (sparse stays CSR, dense stays dense); w (m,)."""
        w = np.asarray(w, float)
        if w.shape != (self.m,):
            raise ValueError(f"w: expected shape ({self.m},), got {w.shape}")
        return (sp.diags(w) @ self.matrix).tocsr() if self.sparse else self.matrix * w[:, None]

    def norm_estimate(self) -> float:
        """||A||_2 (:func:`spectral_norm`: Lanczos, rel. tol 1e-12)."""
        return spectral_norm(self.matrix)

    def row_blocks(self, max_entries: int = EXTENDED_BLOCK):
        """(rows, block) pairs covering A: a dense A in blocks of rows converted to
        ``np.longdouble`` (at most ``max_entries`` entries each, so the products keep their
        digits without an extended copy of A, 2x its size); a sparse A as one float block."""
        A = self.matrix
        if self.sparse:
            yield slice(0, self.m), A
            return
        step = max(1, max_entries // max(self.n, 1))
        for i0 in range(0, self.m, step):
            rows = slice(i0, min(self.m, i0 + step))
            yield rows, np.asarray(A[rows], np.longdouble)

    @property
    def extended_dtype(self):
        """The dtype of :meth:`row_blocks`' products: longdouble for a dense A, float for a
        sparse one (scipy sparse products have no extended precision)."""
        return float if self.sparse else np.longdouble


__all__ = ["DataOperator", "EXTENDED_BLOCK", "KINDS", "spectral_norm"]
