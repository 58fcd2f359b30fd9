"""The hand eigenspace: PCA of the hand joints over the training demonstrations."""

from __future__ import annotations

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
        `basis` (n_h, k), orthonormal columns: the top-k right singular vectors of the centred
        hand-joint samples, each signed so that its largest-magnitude entry is positive (the
        first such entry on a tie); and `mean` (n_h,), the mean over all samples. With no hand
        joints, a (0, 0) basis and a (0,) mean.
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
    mean = data.mean(axis=0)
    _, _, vt = np.linalg.svd(data - mean, full_matrices=False)
    if vt.shape[0] < k:
        # fewer samples than k: complete the basis orthonormally (directions of zero variance)
        q_full, _ = np.linalg.qr(np.concatenate([vt.T, np.eye(n_h)], axis=1))
        vt = q_full[:, :n_h].T
    basis = vt[:k].T.copy()
    for j in range(k):
        col = basis[:, j]
        if col[np.argmax(np.abs(col))] < 0:
            basis[:, j] = -col
    return np.ascontiguousarray(basis), np.ascontiguousarray(mean)
