"""Surface normals by PCA of each point's nearest neighbours (pure).

The neighbours come from a KD-tree; the covariance and its smallest eigenvector are one
compiled pass over the query points when numba is installed (``semloc[fast]``), else
batched numpy (``einsum`` and ``eigh``). Both call LAPACK's symmetric eigensolver on
the same 3 x 3 matrices, so they give the same normals up to sign (a normal's sign is
arbitrary here; ICP's point-to-plane step does not depend on it).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .._optional import OptionalKernels


def _build():
    """The compiled PCA kernel, or None without numba."""
    try:
        import numba
    except ImportError:
        return None

    @numba.njit(nogil=True, cache=True)
    def pca_normals(points, nb):  # pragma: no cover
        """(Q, 3) smallest-eigenvalue eigenvectors of the covariance of points[nb[i]]
        (nb: (Q, k) indices) about their mean."""
        q, k = nb.shape
        out = np.empty((q, 3))
        cov = np.empty((3, 3))
        nbr = np.empty((k, 3))
        for i in range(q):
            m0 = 0.0
            m1 = 0.0
            m2 = 0.0
            for j in range(k):
                p = nb[i, j]
                nbr[j, 0] = points[p, 0]
                nbr[j, 1] = points[p, 1]
                nbr[j, 2] = points[p, 2]
                m0 += nbr[j, 0]
                m1 += nbr[j, 1]
                m2 += nbr[j, 2]
            m0 /= k
            m1 /= k
            m2 /= k
            for j in range(k):
                nbr[j, 0] -= m0
                nbr[j, 1] -= m1
                nbr[j, 2] -= m2
            for a in range(3):
                for b in range(3):
                    s = 0.0
                    for j in range(k):
                        s += nbr[j, a] * nbr[j, b]
                    cov[a, b] = s
            _, v = np.linalg.eigh(cov)
            out[i, 0] = v[0, 0]
            out[i, 1] = v[1, 0]
            out[i, 2] = v[2, 0]
        return out

    return pca_normals


_KERNELS = OptionalKernels(_build)

#: within the block, normals take the numpy path (tests compare the two in one process)
numpy_only = _KERNELS.off


def estimate_normals(
    points: np.ndarray, k: int = 12, tree=None, at: np.ndarray | None = None
) -> np.ndarray:
    """Unit surface normals (Q, 3) float64 by PCA of the ``k`` nearest neighbours among
    ``points`` (N, 3) of each query location ``at`` (Q, 3; default: every point).
    Sign arbitrary; ``tree``: a cKDTree of ``points`` to reuse."""
    n = len(points)
    at = points if at is None else at
    if n < 3:
        return np.tile([0.0, 0.0, 1.0], (len(at), 1))
    tree = tree if tree is not None else cKDTree(points)
    _, nb = tree.query(at, k=min(k, n))
    pts = np.ascontiguousarray(points, dtype=np.float64)
    nb = np.asarray(nb, np.int64).reshape(len(at), min(k, n))
    kernel = _KERNELS.get()
    if kernel is not None and not _KERNELS.switched_off and len(nb):
        return kernel(pts, nb)
    nbr = pts[nb]  # (Q, k, 3)
    nbr -= nbr.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nbr, nbr)
    _, vecs = np.linalg.eigh(cov)
    return vecs[:, :, 0]
