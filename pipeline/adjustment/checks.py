"""Boundary checks shared by the adjustments: observation covariances as the callers pass them."""

from __future__ import annotations

import numpy as np

from ..errors import AdjustmentError


def checked_covariances(cov, shape: tuple[int, ...], where: str, what: str, per: str) -> np.ndarray:
    """cov as a float array when it has `shape`, finite entries and positive-definite trailing 2-D matrices; else an
    AdjustmentError that names `where` (the function), `what` (the argument) and `per` (one matrix per what)."""
    arr = np.asarray(cov, dtype=float)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise AdjustmentError(
            f"{where}: expected {what} of shape {shape} with finite entries, found shape {arr.shape}; fix: pass one "
            f"covariance per {per}"
        )
    try:
        np.linalg.cholesky(arr)
    except np.linalg.LinAlgError as exc:
        raise AdjustmentError(
            f"{where}: expected positive-definite covariances {what}, found a singular or indefinite one; fix: check "
            "the covariances' units and symmetry"
        ) from exc
    return arr
