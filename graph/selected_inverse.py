"""Chosen entries of the inverse of a sparse SPD matrix (the covariance from an information
matrix) without forming the inverse: Takahashi's recurrence on a sparse LDLᵀ factor.

With ``P Λ Pᵀ = L D Lᵀ`` (L unit lower) and ``Z = (P Λ Pᵀ)⁻¹``, ``Z L = L⁻ᵀ D⁻¹`` is upper
triangular, so for each column ``j``, over the rows ``S`` where ``L[S, j] ≠ 0``:

    Z[S, j] = -Z[S, S] L[S, j],    Z[j, j] = 1 / D[j] - L[S, j]ᵀ Z[S, j],

from the last column to the first; ``Z[S, S]`` is already known because the factor's pattern
is chordal (the symbolic pattern, from the elimination tree: SuperLU's numeric factor leaves out
the entries that came out exactly zero). The entries wanted off ``Λ``'s pattern join it as
structural zeros before the factorisation. The cost is that of the factor's pattern, not of
the dense inverse.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spl


class SelectedInverse:
    """``Λ⁻¹`` at the entries of ``Λ``'s pattern and of ``wanted`` (index pairs), from one
    factorisation of ``information`` (n×n, sparse, SPD). Raises ``RuntimeError`` when singular."""

    def __init__(self, information: sp.spmatrix, wanted: np.ndarray) -> None:
        c = sp.coo_matrix(information)
        n = c.shape[0]
        a, b = np.asarray(wanted, int).reshape(-1, 2).T
        # explicit zeros (not summed away) put the wanted entries in the factor's pattern
        lam = sp.csc_matrix(
            (np.r_[c.data, np.zeros(2 * len(a))], (np.r_[c.row, a, b], np.r_[c.col, b, a])),
            shape=(n, n),
        )
        lu = spl.splu(
            lam, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
        )
        d = lu.U.diagonal()
        if not np.array_equal(lu.perm_r, lu.perm_c) or not np.all(d > 0):
            raise RuntimeError("information matrix not positive definite")
        self._where = lu.perm_c  # original index -> factor's index
        pattern = _cholesky_pattern(lam, lu.perm_c)
        L0 = sp.csc_matrix(lu.L)
        L0.sort_indices()
        self._rows = pattern
        self._vals: list[np.ndarray] = [np.empty(0)] * n
        self._diag = np.empty(n)
        self._keys: np.ndarray | None = None
        ip, ix, vx = L0.indptr, L0.indices, L0.data
        for j in range(n - 1, -1, -1):
            S = pattern[j]
            # L's values on the symbolic pattern (SuperLU leaves out entries that came out 0)
            r0, v0 = ix[ip[j] : ip[j + 1]], vx[ip[j] : ip[j + 1]]
            pos = np.minimum(np.searchsorted(r0, S), len(r0) - 1)
            lj = np.where(r0[pos] == S, v0[pos], 0.0)
            m = len(S)
            Zss = np.empty((m, m))
            for p, k in enumerate(S):
                Zss[p, p] = self._diag[k]
                if p + 1 < m:
                    v = self._vals[k][np.searchsorted(pattern[k], S[p + 1 :])]
                    Zss[p + 1 :, p] = v
                    Zss[p, p + 1 :] = v
            zj = -Zss @ lj
            self._vals[j] = zj
            self._diag[j] = 1.0 / d[j] - lj @ zj

    def blocks(self, index: np.ndarray) -> np.ndarray:
        """``Λ⁻¹[i][:, i]`` for each row ``i`` of ``index`` (P, m), original indices: (P, m, m)."""
        f = self._where[np.asarray(index, int)]
        a, b = f[:, :, None], f[:, None, :]
        h, j = np.broadcast_arrays(np.maximum(a, b), np.minimum(a, b))
        if self._keys is None:
            n = len(self._diag)
            cols = np.repeat(np.arange(n), [len(r) for r in self._rows])
            self._keys = cols * n + np.concatenate(self._rows)
            self._zvals = np.concatenate(self._vals)
        n = len(self._diag)
        key = j.ravel() * n + h.ravel()
        pos = np.minimum(np.searchsorted(self._keys, key), max(len(self._keys) - 1, 0))
        out = (
            np.where(self._keys[pos] == key, self._zvals[pos], np.nan)
            if len(self._keys)
            else (np.full(len(key), np.nan))
        )
        diag = h.ravel() == j.ravel()
        out[diag] = self._diag[j.ravel()[diag]]
        if np.isnan(out).any():
            raise ValueError("SelectedInverse.blocks: an entry neither in the pattern nor wanted")
        return out.reshape(h.shape)


def _cholesky_pattern(lam: sp.csc_matrix, perm: np.ndarray) -> list[np.ndarray]:
    """The rows below the diagonal of each column of the Cholesky factor of ``lam`` permuted
    (``lam[a, b]`` at ``perm[a], perm[b]``), by the elimination tree: a column's pattern is its
    own entries below the diagonal and its children's, less itself."""
    n = lam.shape[0]
    c = lam.tocoo()
    r, k = perm[c.row], perm[c.col]
    below = r > k
    B = sp.csc_matrix((np.ones(int(below.sum())), (r[below], k[below])), shape=(n, n))
    B.sort_indices()
    children: list[list[int]] = [[] for _ in range(n)]
    out: list[np.ndarray] = [np.empty(0, int)] * n
    for j in range(n):
        rows = set(B.indices[B.indptr[j] : B.indptr[j + 1]].tolist())
        for ch in children[j]:
            rows.update(out[ch].tolist())
        rows.discard(j)
        out[j] = np.array(sorted(rows), int)
        if len(out[j]):
            children[int(out[j][0])].append(j)
    return out
