"""The weight coefficient matrices Q_Y of the derived observations: the seed's Table 2, cases 1-7 (eq. 7A-11B).
Pure numpy, no I/O.

Every case gives, per model, the covariance of its derived observations (mm^2; Q_Y = that / sigma0^2, eq. 7A) as

    Sigma_Y = blockdiag(D_o) + U U^T,

D_o (2, 2) per derived observation o (one point on one photo) and U (2N_obs, q) a low-rank factor coupling all of a
model's observations (the orientation's error, common to the model), q = 0, 5 or 10. The adjustment takes U as q
nuisance parameters per model with a unit prior -- the exact equivalent of weighting with Sigma_Y^-1, which keeps
the point blocks of the normal equations separate.

Cases (Table 2):
  1  eq. 9A, 9B and 9C:  Sigma_Yk = B_k Q_M B_k^T + K G_k Q_R G_k^T,  Sigma_Y1Y2 = K G_1 Q_R G_2^T,  K = sigma_PY^2 /
     sigma0^2: here the relative orientation's own variance factor sigma0_RO^2 (the seed prints sigma_PY / sigma0);
  2  eq. 9A, 9B without 9C (K = 1): the two photos' orientation terms independent;
  3  B_k Q_M B_k^T alone;   4  its diagonal;
  5, 6  Q_Y = Q_I (eq. 11A): sigma = S(r) of eq. 11B at the derived point, C1 = 4.1 or 6.1;
  7  the unit matrix (S = sigma0: C1 = sigma0, C2 = C3 = 0).
Q_M = (B^T Q_I^-1 B)^-1 (eq. 10, printed without its inverse): the intersection of the model point from the four
measured film coordinates with the orientation held fixed, Q_I from the photos' sigma_um or S(r). G_k is the total
dY_k/dX_R: the seed measured M in the instrument, independently of the computed X_R, but here M is intersected with
X_R and moves with it, so G_k = H_k + B_k dM/dX_R = (I - B G_l) H per point (G_l the intersection's gain). With that
9A-9C are the first-order covariance of these derived observations (M's own error and X_R's are uncorrelated to first
order, relative.py) except for the own-point term B_1 Q_M B_2^T between the photos, which the seed leaves out; with
it Sigma_Y would be singular (a point's four derived coordinates satisfy the coplanarity exactly: rank 3, not 4).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import AdjustmentError
from .derived_observations import SEED_RADIAL_C_UM, StereoModel, radial_sigma_um

KINDS = ("unit", "radial", "propagated")


@dataclass(frozen=True)
class Weighting:
    """One weighting case. kind: 'unit' (sigma0 for every coordinate), 'radial' (S(r), eq. 11A/11B, c_um = C1..C3)
    or 'propagated' (eq. 9A-10 with Q_I from the photos' sigma or S(r) with c_um); for 'propagated':
    orientation (the K G Q_R G^T terms), cross (eq. 9C: one orientation error shared by both photos of a model, else
    one each), k_from_relative (K = sigma0_RO^2, else 1) and diagonal (keep only the variances, case 4)."""

    name: str
    kind: str = "unit"
    c_um: tuple[float, float, float] = SEED_RADIAL_C_UM
    orientation: bool = True
    cross: bool = True
    k_from_relative: bool = True
    diagonal: bool = False

    def __post_init__(self):
        if self.kind not in KINDS or len(self.c_um) != 3:
            raise AdjustmentError(
                f"Weighting {self.name!r}: expected kind one of {KINDS} and three coefficients c_um, found "
                f"{self.kind!r} and {self.c_um!r}; fix: use Weighting.seed_case(1..7) or spell the case out"
            )

    @classmethod
    def seed_case(cls, case: int, c1_um: float | None = None) -> Weighting:
        """Table 2's case 1..7; c1_um overrides C1 (case 6 is case 5 with C1 = 6.1)."""
        if case not in SEED_CASES:
            raise AdjustmentError(
                f"Weighting.seed_case: expected a case of Table 2 in 1..7, found {case!r}; fix: pick one of 1..7"
            )
        w = SEED_CASES[case]
        if c1_um is None:
            return w
        return cls(w.name, w.kind, (float(c1_um), *w.c_um[1:]), w.orientation, w.cross, w.k_from_relative, w.diagonal)

    @property
    def has_nuisance(self) -> bool:
        return self.kind == "propagated" and self.orientation and not self.diagonal


SEED_CASES = {
    1: Weighting("case1", "propagated"),
    2: Weighting("case2", "propagated", cross=False, k_from_relative=False),
    3: Weighting("case3", "propagated", orientation=False),
    4: Weighting("case4", "propagated", orientation=False, diagonal=True),
    5: Weighting("case5", "radial"),
    6: Weighting("case6", "radial", c_um=(6.1, 0.017, 0.000567)),
    7: Weighting("case7", "unit"),
}


@dataclass(frozen=True)
class DerivedCovariance:
    """One model's Sigma_Y = blockdiag(own_mm2) + U U^T: own_mm2 (N, 2, 2, 2) per point, photo, (x, z) x (x, z);
    nuisance_mm (N, 2, 2, q) the rows of U, or None (q = 0)."""

    own_mm2: np.ndarray
    nuisance_mm: np.ndarray | None

    @property
    def n_nuisance(self) -> int:
        return 0 if self.nuisance_mm is None else self.nuisance_mm.shape[-1]

    def dense_mm2(self) -> np.ndarray:
        """(4N, 4N) Sigma_Y in the order point, photo, (x, z): for small models and tests."""
        n = len(self.own_mm2)
        cov = np.zeros((n, 2, 2, n, 2, 2))
        idx = np.arange(n)
        for s in range(2):
            cov[idx, s, :, idx, s, :] = self.own_mm2[:, s]
        cov = cov.reshape(4 * n, 4 * n)
        if self.nuisance_mm is not None:
            u = self.nuisance_mm.reshape(4 * n, -1)
            cov += u @ u.T
        return cov


def intersection_covariance_m2(model: StereoModel, c_um: Sequence[float] = SEED_RADIAL_C_UM):
    """Eq. 10 and 11A: ((N, 3, 3) Q_M in model units^2 (at the absolute film covariances, mm^2), (N, 4, 4) Q_I in
    mm^2): the model point from its four measured film coordinates with the orientation held fixed, Q_I from the
    photos' sigma where given, else S(r) (um) at each measured point."""
    if model.sigma_given:
        sig = model.film_sigma_mm.reshape(-1, 4)
    else:
        r = np.linalg.norm(model.film_mm, axis=2)
        sig = np.repeat(radial_sigma_um(r, c_um)[..., None], 2, axis=2).reshape(-1, 4) * 1e-3
    q_i = np.zeros((len(sig), 4, 4))
    q_i[:, np.arange(4), np.arange(4)] = sig**2
    b = model.film_jacobian_mm_per_m.reshape(-1, 4, 3)
    q_m = np.linalg.inv(np.einsum("nki,nk,nkj->nij", b, 1.0 / sig**2, b))
    return q_m, q_i


def derived_covariance(model: StereoModel, weighting: Weighting, sigma0_um: float) -> DerivedCovariance:
    """Sigma_Y of one model's derived observations under a weighting case (module docstring)."""
    n = len(model.ids)
    eye = np.broadcast_to(np.eye(2), (n, 2, 2, 2))
    if weighting.kind == "unit":
        return DerivedCovariance((sigma0_um * 1e-3) ** 2 * eye, None)
    if weighting.kind == "radial":
        s_mm = radial_sigma_um(np.linalg.norm(model.derived_film_mm, axis=2), weighting.c_um) * 1e-3
        return DerivedCovariance(s_mm[..., None, None] ** 2 * eye, None)
    q_m, q_i = intersection_covariance_m2(model, weighting.c_um)
    b = model.film_jacobian_mm_per_m  # (N, 2, 2, 3)
    own = np.einsum("nsai,nij,nsbj->nsab", b, q_m, b)
    if weighting.diagonal:
        own = own * np.eye(2)
    if not weighting.has_nuisance:
        return DerivedCovariance(own, None)
    b4 = b.reshape(n, 4, 3)
    gain = q_m @ np.einsum("nki,nkl->nil", b4, np.linalg.inv(q_i))  # G_l (N, 3, 4)
    g_total = (np.eye(4) - b4 @ gain) @ model.orientation_jacobian_mm_per_rad.reshape(n, 4, 5)  # (N, 4, 5)
    k = model.relative.sigma0**2 if weighting.k_from_relative else 1.0
    chol = np.sqrt(k) * np.linalg.cholesky(model.relative.cov_prior_rad2)
    u = (g_total @ chol).reshape(n, 2, 2, 5)
    if not weighting.cross:  # case 2: each photo its own draw of the orientation's error
        side = np.eye(2)[:, None, :, None, None]  # (photo of the copy, 1, photo, 1, 1)
        u = np.concatenate([u * side[0], u * side[1]], axis=-1)
    return DerivedCovariance(own, u)
