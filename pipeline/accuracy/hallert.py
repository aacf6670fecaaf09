"""Hallert, "Weight distribution in stereoscopic models after adjustment of coordinates in plan and height"
(Photogrammetric Engineering; seeds/001): the separate plan and height adjustments with his closed forms as the
paper writes them, and their rigorous least-squares counterparts.

Frames. Hallert's model is aerial: "plan" is the ground (X, Y), "height" the elevation h along the viewing
direction. In this project's close-range object frame (camera/frames.py) the viewing direction is the depth Y, so
    Hallert's plan (X, Y)  ->  this project's (X, Z)   (the two coordinates across the viewing direction)
    Hallert's height h     ->  this project's depth Y
PLAN_AXES and HEIGHT_AXIS pick them out of (N, 3) object coordinates. Symbols below are Hallert's, with his
Y read as our Z. Any one length unit works if every input uses it (the paper uses mm on the photo scale);
the names say m.

Plan (4 parameters, about the centre of gravity of the given points):
    X_v = V cos(alpha) dx_v + V sin(alpha) dz_v + X_s,   Z_v = -V sin(alpha) dx_v + V cos(alpha) dz_v + Z_s
    v_X = dX_s + dZ_v d_alpha + dX_v dV' + (X'_v - X_v),   v_Z = dZ_s - dX_v d_alpha + dZ_v dV' + (Z'_v - Z_v)
with dX_v, dZ_v the given points' coordinates from their centre of gravity, [ss] = [dX^2] + [dZ^2],
mu = sqrt([vv] / oe), oe = 2n - 4, and m = mu sqrt(1/n + S^2/[ss] + k), k = i^2/mu^2, i the pointing error of
the new point and S its distance from the centre of gravity. The paper calls m the radial mean error; the
expression is the standard error of each plan coordinate (X and Z alike, uncorrelated), and that is how the
tests check it.

Height (3 parameters): v_v = dh0 + X_v d_eta - Z_v d_xi + h_v, h = h_observed - h_given, X, Z from the given
points' centre of gravity; Delta = [XX][ZZ] - [XZ]^2; weight coefficients 1/n, [ZZ]/Delta, [XX]/Delta,
[XZ]/Delta; mu = sqrt([vv] / (n - 3)); Q_v = 1/n + (X_v^2 [ZZ] + Z_v^2 [XX] - 2 X_v Z_v [XZ]) / Delta and
m = mu sqrt(Q_v + k).

The scanned text drops the minus before the last fraction of both [vv] expressions and prints [Y - Y] for
[Y' - Y]; the normal equations leave no doubt (tests/test_hallert.py checks both against them).

The fits take leading batch dimensions on the measured side, so a Monte Carlo runs as one array operation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..adjustment.similarity import similarity_jacobian
from ..errors import AdjustmentError

PLAN_AXES = (0, 2)  # object X, Z: Hallert's plan X, Y
HEIGHT_AXIS = 1  # object Y (depth): Hallert's height


def hallert_k(pointing_error_m, mu_m):
    """k = i^2 / mu^2 (dimensionless): Hallert's i = 0.02 mm with mu = 0.05 mm gives k = 0.16."""
    return np.asarray(pointing_error_m, dtype=float) ** 2 / np.asarray(mu_m, dtype=float) ** 2


def _control(given_xz_m, minimum: int, what: str) -> np.ndarray:
    g = np.asarray(given_xz_m, dtype=float)
    if g.ndim != 2 or g.shape[1] != 2 or not np.all(np.isfinite(g)):
        raise AdjustmentError(
            f"{what}: expected the control points' plan coordinates as a finite (n, 2) array (object X, Z), found "
            f"shape {g.shape}; fix: pass points_m[:, PLAN_AXES]"
        )
    if len(g) < minimum:
        raise AdjustmentError(
            f"{what}: expected at least {minimum} control points (one more than the parameters, for mu), found "
            f"{len(g)}; fix: add control points"
        )
    return g


def _plan_sums(given_xz_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    centroid = given_xz_m.mean(axis=0)
    dev = given_xz_m - centroid
    ss = float(np.sum(dev * dev))
    if not ss > 0:
        raise AdjustmentError(
            "plan: expected control points at distinct positions, found them all at one point ([ss] = 0); fix: "
            "spread the control points over the model"
        )
    return centroid, dev, ss


def _height_sums(control_xz_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centroid (2,), deviations (n, 2), ([XX], [ZZ], [XZ], Delta))."""
    centroid = control_xz_m.mean(axis=0)
    dev = control_xz_m - centroid
    xx, zz, xz = np.sum(dev[:, 0] ** 2), np.sum(dev[:, 1] ** 2), np.sum(dev[:, 0] * dev[:, 1])
    delta = xx * zz - xz * xz
    if not delta > 1e-12 * (xx + zz) ** 2:
        raise AdjustmentError(
            "height: expected control points not all on one line in plan (the tilt about it is undetermined), "
            f"found [XX][ZZ] - [XZ]^2 = {delta:.3g}; fix: add a control point off the line"
        )
    return centroid, dev, np.array([xx, zz, xz, delta])


def plan_mean_error_m(given_xz_m, points_xz_m, mu_m: float, pointing_error_m: float = 0.0) -> np.ndarray:
    """Hallert's m = mu sqrt(1/n + S^2/[ss] + k) at (M, 2) points for control at (n, 2): (M,) m.

    Plan = object (X, Z), across the viewing direction (Hallert's ground X, Y); m is each coordinate's standard
    error, S the distance from the control's centre of gravity."""
    g = _control(given_xz_m, 3, "plan_mean_error_m")
    centroid, _, ss = _plan_sums(g)
    s2 = np.sum((np.asarray(points_xz_m, dtype=float) - centroid) ** 2, axis=-1)
    return mu_m * np.sqrt(1.0 / len(g) + s2 / ss + hallert_k(pointing_error_m, mu_m))


def height_weight_coefficient(control_xz_m, points_xz_m) -> np.ndarray:
    """Hallert's Q_v = 1/n + (X_v^2 [ZZ] + Z_v^2 [XX] - 2 X_v Z_v [XZ]) / Delta at (M, 2) points: (M,).

    The weight coefficient of the height (object depth Y, Hallert's h) at plan positions in object (X, Z)
    (Hallert's X, Y), for control at (n, 2) plan positions."""
    g = _control(control_xz_m, 4, "height_weight_coefficient")
    centroid, _, (xx, zz, xz, delta) = _height_sums(g)
    p = np.asarray(points_xz_m, dtype=float) - centroid
    x, z = p[..., 0], p[..., 1]
    return 1.0 / len(g) + (x * x * zz + z * z * xx - 2.0 * x * z * xz) / delta


def height_mean_error_m(control_xz_m, points_xz_m, mu_m: float, pointing_error_m: float = 0.0) -> np.ndarray:
    """Hallert's m = mu sqrt(Q_v + k) of the height at (M, 2) points: (M,) m. Height = object depth Y (Hallert's
    h), plan positions in object (X, Z) (Hallert's X, Y)."""
    q = height_weight_coefficient(control_xz_m, points_xz_m)
    return mu_m * np.sqrt(q + hallert_k(pointing_error_m, mu_m))


@dataclass(frozen=True)
class PlanAdjustment:
    """Hallert's plan adjustment: model (x, z) -> object (X, Z) by a 4-parameter similarity. Batch shape (...).
    Plan = the two coordinates across the viewing direction, Hallert's ground (X, Y) read as object (X, Z).

    given_xz_m: (n, 2) the control points' object X, Z; given_centroid_xz_m: (2,) their centre of gravity
    (X_s, Z_s before correction); model_centroid_xz_m: (..., 2) the model points' centre of gravity; scale0,
    alpha0_rad: (...) preliminary V and alpha; d_centroid_xz_m: (..., 2) (dX_s, dZ_s); d_alpha_rad, d_scale_rel:
    (...) d_alpha and dV' = dV / V; ss_m2: [ss]; vv_m2: (...) [vv] by Hallert's expression; redundancy: 2n - 4.
    """

    given_xz_m: np.ndarray
    given_centroid_xz_m: np.ndarray
    model_centroid_xz_m: np.ndarray
    scale0: np.ndarray
    alpha0_rad: np.ndarray
    d_centroid_xz_m: np.ndarray
    d_alpha_rad: np.ndarray
    d_scale_rel: np.ndarray
    ss_m2: float
    vv_m2: np.ndarray
    redundancy: int

    @property
    def scale(self) -> np.ndarray:
        return self.scale0 * (1.0 + self.d_scale_rel)

    @property
    def alpha_rad(self) -> np.ndarray:
        return self.alpha0_rad + self.d_alpha_rad

    @property
    def mu_m(self) -> np.ndarray:
        """mu = sqrt([vv] / (2n - 4)), the standard error of one plan coordinate of a control point."""
        return np.sqrt(np.maximum(self.vv_m2, 0.0) / self.redundancy)

    def apply(self, model_xz_m) -> np.ndarray:
        """(..., M, 2) model (x, z) -> (..., M, 2) object (X, Z)."""
        d = np.asarray(model_xz_m, dtype=float) - self.model_centroid_xz_m[..., None, :]
        a = (self.scale * np.cos(self.alpha_rad))[..., None]
        b = (self.scale * np.sin(self.alpha_rad))[..., None]
        centre = self.given_centroid_xz_m + self.d_centroid_xz_m
        return np.stack([a * d[..., 0] + b * d[..., 1], a * d[..., 1] - b * d[..., 0]], axis=-1) + centre[..., None, :]

    def mean_error_m(self, points_xz_m, pointing_error_m: float = 0.0) -> np.ndarray:
        """(..., M) Hallert's m at (M, 2) object (X, Z) points with this fit's mu."""
        g = self.given_xz_m
        s2 = np.sum((np.asarray(points_xz_m, dtype=float) - self.given_centroid_xz_m) ** 2, axis=-1)
        mu = self.mu_m[..., None]
        return mu * np.sqrt(1.0 / len(g) + s2 / self.ss_m2 + hallert_k(pointing_error_m, mu))


def fit_plan(given_xz_m, model_xz_m, preliminary: tuple[float, float] | None = None) -> PlanAdjustment:
    """Hallert's plan adjustment of (..., n, 2) model (x, z) to (n, 2) given object (X, Z), n >= 3. Plan is
    Hallert's ground (X, Y) read as object (X, Z); use points_m[:, PLAN_AXES].

    preliminary: (V, alpha_rad) to linearise about; default Hallert's own preliminary, the means of the per-point
    scale and rotation weighted by the squared distances from the centre of gravity -- for the linear form
    (V cos alpha, V sin alpha) that is already the least-squares solution, so the corrections then stay second
    order (dV' ~ [vv] / [ss], from using the given points' dX, dZ in the coefficients as the paper does).
    """
    g = _control(given_xz_m, 3, "fit_plan")
    m = np.asarray(model_xz_m, dtype=float)
    if m.shape[-2:] != g.shape or not np.all(np.isfinite(m)):
        raise AdjustmentError(
            f"fit_plan: expected model coordinates of shape (..., {len(g)}, 2) and finite, found {m.shape}; fix: "
            "pass the model (x, z) of the same control points, in the same order"
        )
    n = len(g)
    centroid, dev, ss = _plan_sums(g)
    m_centroid = m.mean(axis=-2)
    dm = m - m_centroid[..., None, :]
    if preliminary is None:
        r2 = np.sum(dm * dm, axis=(-2, -1))
        a = np.sum(dev[:, 0] * dm[..., 0] + dev[:, 1] * dm[..., 1], axis=-1) / r2
        b = np.sum(dev[:, 0] * dm[..., 1] - dev[:, 1] * dm[..., 0], axis=-1) / r2
        scale0, alpha0 = np.hypot(a, b), np.arctan2(b, a)
    else:
        scale0 = np.broadcast_to(float(preliminary[0]), m_centroid.shape[:-1])
        alpha0 = np.broadcast_to(float(preliminary[1]), m_centroid.shape[:-1])
        a, b = scale0 * np.cos(alpha0), scale0 * np.sin(alpha0)
    a, b = a[..., None], b[..., None]
    # X' - X and Z' - Z: preliminary transform of the model minus the given coordinates.
    dx = a * dm[..., 0] + b * dm[..., 1] + centroid[0] - g[:, 0]
    dz = a * dm[..., 1] - b * dm[..., 0] + centroid[1] - g[:, 1]
    sx, sz = dx.sum(-1), dz.sum(-1)
    rot_num = np.sum(dx * dev[:, 1], -1) - np.sum(dz * dev[:, 0], -1)  # [(X'-X) dY] - [(Y'-Y) dX]
    scale_num = np.sum(dx * dev[:, 0], -1) + np.sum(dz * dev[:, 1], -1)  # [(X'-X) dX] + [(Y'-Y) dY]
    vv = np.sum(dx * dx + dz * dz, -1) - (sx * sx + sz * sz) / n - (rot_num**2 + scale_num**2) / ss
    return PlanAdjustment(
        given_xz_m=g,
        given_centroid_xz_m=centroid,
        model_centroid_xz_m=m_centroid,
        scale0=scale0,
        alpha0_rad=alpha0,
        d_centroid_xz_m=np.stack([-sx / n, -sz / n], axis=-1),
        d_alpha_rad=-rot_num / ss,
        d_scale_rel=-scale_num / ss,
        ss_m2=ss,
        vv_m2=vv,
        redundancy=2 * n - 4,
    )


@dataclass(frozen=True)
class HeightAdjustment:
    """Hallert's height adjustment: the model as a solid, shifted in height and tilted about two axes. Height is
    Hallert's elevation h read as object depth Y, his plan (X, Y) as object (X, Z). Batch shape (...).

    control_xz_m: (n, 2) object X, Z of the control points; centroid_xz_m: (2,) their centre of gravity;
    dh0_m, d_eta, d_xi: (...) the corrections (d_eta, d_xi dimensionless, rad); sums_m2: ([XX], [ZZ], [XZ]) and
    delta_m4 = [XX][ZZ] - [XZ]^2; vv_m2: (...) [vv] by Hallert's expression; redundancy: n - 3.
    """

    control_xz_m: np.ndarray
    centroid_xz_m: np.ndarray
    dh0_m: np.ndarray
    d_eta: np.ndarray
    d_xi: np.ndarray
    sums_m2: np.ndarray
    delta_m4: float
    vv_m2: np.ndarray
    redundancy: int

    @property
    def weight_coefficients(self) -> dict[str, float]:
        """Hallert's [aa] = 1/n for dh0, [bb] = [ZZ]/Delta for d_eta, [cc] = [XX]/Delta for d_xi, [bc] = [XZ]/Delta."""
        xx, zz, xz = self.sums_m2
        return {
            "alpha_alpha": 1.0 / len(self.control_xz_m),
            "beta_beta": zz / self.delta_m4,
            "gamma_gamma": xx / self.delta_m4,
            "beta_gamma": xz / self.delta_m4,
        }

    @property
    def mu_m(self) -> np.ndarray:
        """mu = sqrt([vv] / (n - 3)), the standard error of one observed height."""
        return np.sqrt(np.maximum(self.vv_m2, 0.0) / self.redundancy)

    def apply(self, points_xz_m, observed_y_m) -> np.ndarray:
        """(..., M) corrected heights (object Y) of points at (M, 2) object (X, Z) observed at (..., M)."""
        p = np.asarray(points_xz_m, dtype=float) - self.centroid_xz_m
        corr = self.dh0_m[..., None] + p[..., 0] * self.d_eta[..., None] - p[..., 1] * self.d_xi[..., None]
        return np.asarray(observed_y_m, dtype=float) + corr

    def mean_error_m(self, points_xz_m, pointing_error_m: float = 0.0) -> np.ndarray:
        """(..., M) Hallert's m = mu sqrt(Q_v + k) at (M, 2) object (X, Z) points with this fit's mu."""
        q = height_weight_coefficient(self.control_xz_m, points_xz_m)
        mu = self.mu_m[..., None]
        return mu * np.sqrt(q + hallert_k(pointing_error_m, mu))


def fit_height(control_xz_m, observed_y_m, given_y_m) -> HeightAdjustment:
    """Hallert's height adjustment from (n, 2) control plan positions (object X, Z: Hallert's X, Y), their
    observed heights (..., n) and given heights (n,) (object depth Y: Hallert's h), n >= 4; use
    points_m[:, PLAN_AXES] and points_m[:, HEIGHT_AXIS]."""
    g = _control(control_xz_m, 4, "fit_height")
    n = len(g)
    obs = np.asarray(observed_y_m, dtype=float)
    given = np.asarray(given_y_m, dtype=float)
    if obs.shape[-1:] != (n,) or given.shape != (n,) or not (np.all(np.isfinite(obs)) and np.all(np.isfinite(given))):
        raise AdjustmentError(
            f"fit_height: expected finite observed heights (..., {n}) and given heights ({n},), found {obs.shape} and "
            f"{given.shape}; fix: pass the depth Y of the same control points, in the same order"
        )
    centroid, dev, (xx, zz, xz, delta) = _height_sums(g)
    h = obs - given
    sh, sxh, szh = h.sum(-1), h @ dev[:, 0], h @ dev[:, 1]  # [h], [Xh], [Yh]
    vv = np.sum(h * h, -1) - sh**2 / n - (xx * szh**2 + zz * sxh**2 - 2.0 * xz * sxh * szh) / delta
    return HeightAdjustment(
        control_xz_m=g,
        centroid_xz_m=centroid,
        dh0_m=-sh / n,
        d_eta=(xz * szh - sxh * zz) / delta,
        d_xi=(xx * szh - xz * sxh) / delta,
        sums_m2=np.array([xx, zz, xz]),
        delta_m4=float(delta),
        vv_m2=vv,
        redundancy=n - 3,
    )


# ---- rigorous counterparts: the least-squares covariance with any weights ------------------------------------------


def _propagate(design: np.ndarray, weight: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """rows (M, a, p) (sum_i design_i^T weight_i design_i)^-1 rows^T for design (n, a, p), weight (n, a, a)."""
    normal = np.einsum("nai,nab,nbj->ij", design, weight, design)
    return rows @ np.linalg.inv(normal) @ rows.transpose(0, 2, 1)


def _plan_design(dev: np.ndarray) -> np.ndarray:
    """(n, 2, 4) rows of Hallert's plan observation equations in (dX_s, dZ_s, d_alpha, dV')."""
    d = np.zeros((len(dev), 2, 4))
    d[:, 0, 0], d[:, 1, 1] = 1.0, 1.0
    d[:, 0, 2], d[:, 0, 3] = dev[:, 1], dev[:, 0]
    d[:, 1, 2], d[:, 1, 3] = -dev[:, 0], dev[:, 1]
    return d


def _height_design(dev: np.ndarray) -> np.ndarray:
    """(n, 1, 3) rows of Hallert's height observation equations in (dh0, d_eta, d_xi)."""
    return np.stack([np.ones(len(dev)), dev[:, 0], -dev[:, 1]], axis=-1)[:, None, :]


def plan_joint_weight_coefficients(given_xz_m, points_xz_m) -> np.ndarray:
    """(2M, 2M) Hallert's plan weight coefficients between every two coordinates of (M, 2) new points (object X, Z;
    point-major: X, Z of point 0, then point 1, ...), r_j N^-1 r_k^T of his equal-weight adjustment on (n, 2)
    control. The transformation's error is common to the points: mu^2 times this is their joint covariance
    (without the pointing error i), and its diagonal is Hallert's 1/n + S^2/[ss]."""
    g = _control(given_xz_m, 3, "plan_joint_weight_coefficients")
    centroid, dev, _ = _plan_sums(g)
    design = _plan_design(dev)
    rows = _plan_design(np.asarray(points_xz_m, dtype=float) - centroid).reshape(-1, 4)
    return rows @ np.linalg.inv(np.einsum("nai,naj->ij", design, design)) @ rows.T


def height_joint_weight_coefficients(control_xz_m, points_xz_m) -> np.ndarray:
    """(M, M) Hallert's height weight coefficients between the heights (object depth Y) of every two of (M, 2) new
    points at object (X, Z), for control at (n, 2): mu^2 times this is their joint covariance without the pointing
    error, and its diagonal is Hallert's Q_v."""
    g = _control(control_xz_m, 4, "height_joint_weight_coefficients")
    centroid, dev, _ = _height_sums(g)
    design = _height_design(dev)
    rows = _height_design(np.asarray(points_xz_m, dtype=float) - centroid)[:, 0, :]
    return rows @ np.linalg.inv(np.einsum("nai,naj->ij", design, design)) @ rows.T


def plan_covariance_m2(
    given_xz_m, points_xz_m, sigma_m=1.0, cov_m2: np.ndarray | None = None, pointing_error_m: float = 0.0
) -> np.ndarray:
    """(M, 2, 2) covariance of object (X, Z) at (M, 2) new points after the least-squares 4-parameter plan
    similarity fitted on (n, 2) control points weighted by cov_m2 (n, 2, 2), else sigma_m (scalar or (n,)),
    plus pointing_error_m^2 I. Plan = object (X, Z), Hallert's (X, Y). With equal sigma it is Hallert's m^2 I."""
    g = _control(given_xz_m, 3, "plan_covariance_m2")
    centroid, dev, _ = _plan_sums(g)
    if cov_m2 is None:
        sig = np.broadcast_to(np.asarray(sigma_m, dtype=float), (len(g),))
        cov_m2 = sig[:, None, None] ** 2 * np.eye(2)
    rows = _plan_design(np.asarray(points_xz_m, dtype=float) - centroid)
    return _propagate(_plan_design(dev), np.linalg.inv(cov_m2), rows) + pointing_error_m**2 * np.eye(2)


def height_variance_m2(control_xz_m, points_xz_m, sigma_m=1.0, pointing_error_m: float = 0.0) -> np.ndarray:
    """(M,) variance of the corrected height (object depth Y) at (M, 2) object (X, Z) points after the
    least-squares 3-parameter height adjustment with control heights of standard deviation sigma_m (scalar or
    (n,)), plus pointing_error_m^2. Height = object depth Y (Hallert's h), plan = object (X, Z) (Hallert's X, Y).
    With equal sigma it is Hallert's sigma^2 Q_v + i^2."""
    g = _control(control_xz_m, 4, "height_variance_m2")
    centroid, dev, _ = _height_sums(g)
    sig = np.broadcast_to(np.asarray(sigma_m, dtype=float), (len(g),))
    rows = _height_design(np.asarray(points_xz_m, dtype=float) - centroid)
    return _propagate(_height_design(dev), 1.0 / sig[:, None, None] ** 2, rows)[:, 0, 0] + pointing_error_m**2


def similarity_covariance_m2(
    control_m, points_m, sigma_m=1.0, cov_m2: np.ndarray | None = None, pointing_error_m: float = 0.0
) -> np.ndarray:
    """(M, 3, 3) covariance of object coordinates at (M, 3) new points after the 7-parameter 3-D similarity
    (adjustment/similarity.py) fitted on (n, 3) control points with errors cov_m2 (n, 3, 3), else sigma_m
    (scalar or (n,)), plus pointing_error_m^2 I; linearised at the control geometry (scale 1, no rotation), so it
    needs no fit: the 3-D analogue of Hallert's plan and height formulas taken together."""
    c = np.asarray(control_m, dtype=float)
    if c.ndim != 2 or c.shape[1] != 3 or len(c) < 3 or not np.all(np.isfinite(c)):
        raise AdjustmentError(
            f"similarity_covariance_m2: expected at least 3 finite control points as an (n, 3) array, found shape "
            f"{c.shape}; fix: pass the control points' object coordinates"
        )
    if cov_m2 is None:
        sig = np.broadcast_to(np.asarray(sigma_m, dtype=float), (len(c),))
        cov_m2 = sig[:, None, None] ** 2 * np.eye(3)
    centroid = c.mean(axis=0)
    design = similarity_jacobian(c, 1.0, np.eye(3), centroid)
    rows = similarity_jacobian(np.asarray(points_m, dtype=float), 1.0, np.eye(3), centroid)
    return _propagate(design, np.linalg.inv(cov_m2), rows) + pointing_error_m**2 * np.eye(3)
