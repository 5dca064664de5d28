"""Modal assurance criterion between two mode sets (columns)."""

from __future__ import annotations

import numpy as np


def mac(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """MAC[i, j] = |aᵢᴴ bⱼ|² / ((aᵢᴴ aᵢ)(bⱼᴴ bⱼ)) for the columns of A and B (same rows)."""
    A = np.atleast_2d(np.asarray(A).T).T
    B = np.atleast_2d(np.asarray(B).T).T
    if A.shape[0] != B.shape[0]:
        raise ValueError(f"mode sets have {A.shape[0]} and {B.shape[0]} rows; expected the same DOF")
    num = np.abs(A.conj().T @ B) ** 2
    den = np.outer(np.sum(np.abs(A) ** 2, axis=0), np.sum(np.abs(B) ** 2, axis=0))
    return num / np.where(den > 0, den, np.inf)
