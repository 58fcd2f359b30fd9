"""The hand eigenspace: PCA of the hand joints over the training demonstrations.

The same bits on every CPU. A LAPACK SVD does not give them: numpy's OpenBLAS picks its
kernels by CPU, and its SkylakeX (AVX-512 Xeon) and Zen kernels fit bases that differ in the
last bits, which 2000 epochs of training amplify into other policies
(`bench/bits_fingerprint.py`, `docs/results/fingerprint/`). So the fit uses only correctly
rounded or elementwise IEEE operations: the mean and the scatter matrix by `math.fsum` (the
correctly rounded sum of the elementwise products), and the
eigenvectors of the small (n_h x n_h) scatter matrix by cyclic Jacobi rotations in Python
floats. A study run on a cluster of mixed CPUs then gives one row per run, whichever CPU ran it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["fit_hand_pca"]


def fit_hand_pca(
    q_list: Sequence[np.ndarray], hand_idx: Sequence[int], k: int = 5
) -> tuple[np.ndarray, np.ndarray]:
    """Fit the hand eigenspace `(E, mu_h)` on demonstrations.

    Args:
        q_list: demonstrations, each a (T_i, n) array of joint positions.
        hand_idx: the indices (into q) of the hand joints, in `hand_joints` order.
        k: number of principal directions kept: 1 <= k <= n_h, or k = 0 when `hand_idx` is
            empty (an arm without a hand: the task space is the palm alone).

    Returns:
        `basis` (n_h, k), orthonormal columns: the top-k principal directions of the hand-joint
        samples (eigenvectors of their scatter matrix about the mean, i.e. the right singular
        vectors of the centred samples; directions of zero variance complete the basis where
        there are fewer samples than k), each signed so that its largest-magnitude entry is
        positive (the first such entry on a tie); and `mean` (n_h,), the mean over all
        samples. With no hand joints, a (0, 0) basis and a (0,) mean. The same bits on every
        CPU (see the module's note).
    """
    hand = [int(i) for i in hand_idx]
    n_h = len(hand)
    if len(set(hand)) != n_h:
        raise ValueError("fit_hand_pca: hand_idx has repeated indices")
    if n_h == 0 and k != 0:
        raise ValueError(f"fit_hand_pca: with no hand joints k must be 0, got {k}")
    if n_h > 0 and not 1 <= k <= n_h:
        raise ValueError(f"fit_hand_pca: k must be in 1..{n_h} (number of hand joints), got {k}")
    if len(q_list) == 0:
        raise ValueError("fit_hand_pca: no demonstrations")
    blocks = []
    for i, q in enumerate(q_list):
        a = np.asarray(q, dtype=np.float64)
        if a.ndim != 2:
            raise ValueError(f"fit_hand_pca: demonstration {i} must be (T, n), got {a.shape}")
        if a.shape[0] == 0:
            continue
        if hand and (max(hand) >= a.shape[1] or min(hand) < -a.shape[1]):
            raise ValueError(f"fit_hand_pca: hand_idx out of range for demonstration {i}")
        if not np.isfinite(a).all():
            raise ValueError(f"fit_hand_pca: demonstration {i} has non-finite values")
        blocks.append(a[:, hand])
    if not blocks:
        raise ValueError("fit_hand_pca: the demonstrations hold no samples")
    if n_h == 0:
        return np.zeros((0, 0)), np.zeros(0)
    data = np.concatenate(blocks, axis=0)
    cols = [np.ascontiguousarray(data[:, j]) for j in range(n_h)]
    mean = np.array([math.fsum(c.tolist()) / data.shape[0] for c in cols])
    centred = [c - m for c, m in zip(cols, mean)]
    scatter = [[0.0] * n_h for _ in range(n_h)]
    for i in range(n_h):
        for j in range(i, n_h):
            scatter[i][j] = scatter[j][i] = math.fsum((centred[i] * centred[j]).tolist())
    values, vectors = _jacobi_eigen(scatter)
    # descending variance; equal variances keep their index order
    order = sorted(range(n_h), key=lambda j: (-values[j], j))[:k]
    basis = np.array([[vectors[i][j] for j in order] for i in range(n_h)])
    for j in range(k):
        col = basis[:, j]
        if col[np.argmax(np.abs(col))] < 0:
            basis[:, j] = -col
    return np.ascontiguousarray(basis), np.ascontiguousarray(mean)


def _jacobi_eigen(a: list[list[float]], sweeps: int = 100) -> tuple[list[float], list[list[float]]]:
    """Eigenvalues and eigenvectors (columns of the second result) of the symmetric matrix
    `a` by cyclic Jacobi rotations (Golub and Van Loan, Algorithm 8.5.3), in Python floats:
    every operation is an IEEE one (`math.sqrt` included), so the result is the same on every
    CPU. Sweeps until every off-diagonal entry is zero or too small to change the diagonal."""
    n = len(a)
    a = [row[:] for row in a]
    v = [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
    for _ in range(sweeps):
        rotated = False
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = a[p][q]
                if abs(apq) <= 1e-300:
                    continue
                app, aqq = a[p][p], a[q][q]
                # an entry too small to change either diagonal entry is set to zero, not
                # rotated away (the sweeps end)
                if abs(app) + 1e2 * abs(apq) == abs(app) and abs(aqq) + 1e2 * abs(apq) == abs(aqq):
                    a[p][q] = a[q][p] = 0.0
                    continue
                theta = (aqq - app) / (2.0 * apq)
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for r in range(n):
                    arp, arq = a[r][p], a[r][q]
                    a[r][p] = c * arp - s * arq
                    a[r][q] = s * arp + c * arq
                for r in range(n):
                    apr, aqr = a[p][r], a[q][r]
                    a[p][r] = c * apr - s * aqr
                    a[q][r] = s * apr + c * aqr
                for r in range(n):
                    vrp, vrq = v[r][p], v[r][q]
                    v[r][p] = c * vrp - s * vrq
                    v[r][q] = s * vrp + c * vrq
                a[p][q] = a[q][p] = 0.0
                rotated = True
        if not rotated:
            break
    return [a[i][i] for i in range(n)], v
