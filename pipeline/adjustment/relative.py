"""Relative orientation of a photo pair from the coplanarity condition. Pure numpy + OpenCV, no I/O.

Datum (the model frame): photo 1's camera frame -- photo 1 at the origin with cam1_from_model = I, the normal
orientation of camera/frames.py (X along film x, Y from the scene back towards the camera, Z up; left-handed like
the object frame, so model points lie at Y < 0) -- and photo 2's projection centre at distance base_length_m from
it, the model scale. Five parameters, all in rad:

    omega, phi, kappa    cam2_from_model = frames.cam_from_object((omega, phi, kappa)) (in degrees there)
    base_azimuth a       b = B (cos e cos a, cos e sin a, sin e): the base turned from X towards Y (depth)
    base_elevation e     and from the XY plane towards Z

For small angles B a and B e are the classical by and bz of dependent relative orientation (bx = B fixed); unlike
by and bz they keep |b| = B, so a base along any direction but +-Z is parameterised without a singularity.

Start: cv2.findEssentialMat (Nister's five-point solver inside RANSAC) and cv2.recoverPose (cheirality) on
normalised coordinates. Refinement: Gauss-Helmert on the coplanarity condition F = b . (r1 x r2) = 0 per point,
r_j = cam_j_from_model^T (x_j, -c_j, z_j) the ray of photo j in the model frame, observations the four ideal film
coordinates of each point with their covariances: the rigorous least-squares orientation (minimum weighted sum of
squared corrections). F is a determinant, so the condition does not care about the frames' handedness.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..camera.exposure import Exposure
from ..camera.frames import CV_FROM_CAM, cam_from_object, rotation_deg_from
from ..camera.model import CameraModel
from ..errors import AdjustmentError
from .checks import checked_covariances
from .intersection import intersect_lsq

N_PARAMETERS = 5
MIN_POINTS = N_PARAMETERS + 1  # one more than the parameters, for a redundancy and hence sigma0
# Correlation-matrix condition number of the normal equations above which two or more of the five parameters
# cannot be told apart (all points on a line, zero base, a critical surface); ~1e4 is usual for narrow fields.
_MAX_CONDITION = 1e12
# Default RANSAC threshold in normalised image units (1 mrad): loose enough for any measurement noise worth
# orienting, tight enough to keep gross mismatches out of the start. Only the start uses it.
_RANSAC_THRESHOLD_NORMALISED = 1e-3

# d R_axis / d angle = G @ R_axis for the elementary rotations of frames.cam_from_object.
_GX = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
_GZ = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
_GY = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class RelativeOrientation:
    """Photo 2 relative to photo 1, in the model frame of the module docstring.

    camera1, camera2: the interior orientations used; cam2_from_model: (3, 3); base_m: (3,) photo 2's projection
    centre, |base_m| = base_length_m; parameters_rad: (5,) (omega, phi, kappa, base_azimuth, base_elevation);
    cov_prior_rad2: (5, 5) their covariance from the observations' covariances as given (sigma0 = 1); sigma0: the
    a-posteriori standard deviation of unit weight, sqrt(weighted sum of squared corrections / redundancy);
    redundancy: N - 5; y_parallax_mm: (N,) signed distance on photo 2's film of each observed point from the
    epipolar line of its photo-1 partner (z1 - z2 in the normal case with the base along +X and c1 = c2);
    corrections_mm: (N, 2, 2) Gauss-Helmert corrections v per point, photo, (x, z) (observed + v satisfies the
    condition exactly); model_points_m: (N, 3) the intersected rays at model scale; model_cov_prior_m2:
    (N, 3, 3) their covariance (sigma0 = 1), the orientation's uncertainty included; model_own_cov_prior_m2:
    (N, 3, 3) the part from each point's own observations (the intersection with the orientation held fixed);
    model_gain_m_per_rad: (N, 3, 5) d(model point) / d(parameters), through which the orientation's error is
    common to all points (joint_model_cov_prior_m2 gives the covariance between points); inliers: (N,) the
    RANSAC consensus of the start, for screening only -- the adjustment uses every point; iterations:
    Gauss-Helmert steps taken.
    """

    camera1: CameraModel
    camera2: CameraModel
    cam2_from_model: np.ndarray
    base_m: np.ndarray
    parameters_rad: np.ndarray
    cov_prior_rad2: np.ndarray
    sigma0: float
    redundancy: int
    y_parallax_mm: np.ndarray
    corrections_mm: np.ndarray
    model_points_m: np.ndarray
    model_cov_prior_m2: np.ndarray
    model_own_cov_prior_m2: np.ndarray
    model_gain_m_per_rad: np.ndarray
    inliers: np.ndarray
    iterations: int

    @property
    def rotation_deg(self) -> tuple[float, float, float]:
        """Photo 2's (omega, phi, kappa) in degrees."""
        return tuple(math.degrees(a) for a in self.parameters_rad[:3])

    @property
    def base_length_m(self) -> float:
        return float(np.linalg.norm(self.base_m))

    @property
    def cov_rad2(self) -> np.ndarray:
        """(5, 5) a-posteriori covariance sigma0^2 cov_prior_rad2."""
        return self.sigma0**2 * self.cov_prior_rad2

    @property
    def model_cov_m2(self) -> np.ndarray:
        """(N, 3, 3) a-posteriori covariance of the model points, sigma0^2 model_cov_prior_m2."""
        return self.sigma0**2 * self.model_cov_prior_m2

    def joint_model_cov_prior_m2(self) -> np.ndarray:
        """(3N, 3N) covariance of all model points together (sigma0 = 1), point-major (x, y, z of point 0, then
        point 1, ...): each point's own block plus G cov_prior_rad2 G^T between every two, G the gains. Points
        share nothing else to first order (_model_point_covariance)."""
        n = len(self.model_points_m)
        g = self.model_gain_m_per_rad.reshape(3 * n, N_PARAMETERS)
        cov = g @ self.cov_prior_rad2 @ g.T
        for k in range(n):
            cov[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] += self.model_own_cov_prior_m2[k]
        return cov

    def exposures(self) -> tuple[Exposure, Exposure]:
        """The two photos as Exposures in the model frame (photo 1 at the origin, unrotated)."""
        return _exposures(self.camera1, self.camera2, self.cam2_from_model, self.base_m)


def base_direction(azimuth_rad: float, elevation_rad: float) -> np.ndarray:
    """(3,) unit base vector (cos e cos a, cos e sin a, sin e) in the model frame."""
    ce = math.cos(elevation_rad)
    return np.array([ce * math.cos(azimuth_rad), ce * math.sin(azimuth_rad), math.sin(elevation_rad)])


def base_derivatives(azimuth_rad: float, elevation_rad: float) -> np.ndarray:
    """(2, 3) d(unit base)/d(azimuth, elevation)."""
    ca, sa, ce, se = math.cos(azimuth_rad), math.sin(azimuth_rad), math.cos(elevation_rad), math.sin(elevation_rad)
    return np.array([[-ce * sa, ce * ca, 0.0], [-se * ca, -se * sa, ce]])


def rotation_derivatives(omega_rad: float, phi_rad: float, kappa_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """(cam_from_object (3, 3), (3, 3, 3) its derivatives by omega, phi, kappa) for R = R_y(k) R_z(p) R_x(o)."""
    rx = cam_from_object((math.degrees(omega_rad), 0.0, 0.0))
    rz = cam_from_object((0.0, math.degrees(phi_rad), 0.0))
    ry = cam_from_object((0.0, 0.0, math.degrees(kappa_rad)))
    d = np.stack([ry @ rz @ _GX @ rx, ry @ _GZ @ rz @ rx, _GY @ ry @ rz @ rx])
    return ry @ rz @ rx, d


def coplanarity_condition(
    film1_mm: np.ndarray, film2_mm: np.ndarray, c1_mm: float, c2_mm: float, parameters_rad, base_length_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """F = b . (r1 x r2) per point and its derivatives.

    film1_mm, film2_mm: (N, 2) ideal film (x, z); parameters_rad: (5,) as in the module docstring. Returns
    F (N,) in m mm^2, dF/dparameters (N, 5) and dF/d(x1, z1, x2, z2) (N, 4).
    """
    om, ph, ka, az, el = (float(p) for p in parameters_rad)
    rot, d_rot = rotation_derivatives(om, ph, ka)
    b = base_length_m * base_direction(az, el)
    d_b = base_length_m * base_derivatives(az, el)
    n = len(film1_mm)
    r1 = np.column_stack([film1_mm[:, 0], np.full(n, -c1_mm), film1_mm[:, 1]])
    p2 = np.column_stack([film2_mm[:, 0], np.full(n, -c2_mm), film2_mm[:, 1]])
    r2 = p2 @ rot  # rows: cam2_from_model^T p2
    b_x_r1 = np.cross(b, r1)
    r1_x_r2 = np.cross(r1, r2)
    f = r1_x_r2 @ b
    d_par = np.empty((n, N_PARAMETERS))
    for k in range(3):
        d_par[:, k] = np.einsum("ni,ni->n", b_x_r1, p2 @ d_rot[k])
    d_par[:, 3:] = r1_x_r2 @ d_b.T
    r2_x_b = np.cross(r2, b)
    d_obs = np.column_stack([r2_x_b[:, 0], r2_x_b[:, 2], b_x_r1 @ rot[0], b_x_r1 @ rot[2]])
    return f, d_par, d_obs


def y_parallax_mm(film1_mm, film2_mm, c1_mm: float, c2_mm: float, cam2_from_model, base_m) -> np.ndarray:
    """(N,) signed distance (mm) on photo 2's film of each film2_mm (N, 2) point from the epipolar line of its
    film1_mm (N, 2) partner, for photo 2 at base_m (3,) with cam2_from_model (3, 3) and photo 1 at the origin,
    unrotated. F is affine in photo 2's film point, F = m . (x2, -c2, z2) with m = R2 (b x r1), so this is exact,
    not linearised; in the normal case (no rotation, base along +X) it is z1 c2 / c1 - z2."""
    n = len(film1_mm)
    r1 = np.column_stack([film1_mm[:, 0], np.full(n, -c1_mm), film1_mm[:, 1]])
    m = np.cross(np.asarray(base_m, dtype=float), r1) @ np.asarray(cam2_from_model, dtype=float).T
    p2 = np.column_stack([film2_mm[:, 0], np.full(n, -c2_mm), film2_mm[:, 1]])
    return np.einsum("ni,ni->n", m, p2) / np.hypot(m[:, 0], m[:, 2])


def _exposures(camera1: CameraModel, camera2: CameraModel, cam2_from_model, base_m) -> tuple[Exposure, Exposure]:
    e1 = Exposure(camera1, np.zeros(3), np.eye(3), camera1.format_mm)
    e2 = Exposure(camera2, np.asarray(base_m, dtype=float), np.asarray(cam2_from_model, dtype=float), camera2.format_mm)
    return e1, e2


def _film(a, what: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise AdjustmentError(
            f"relative_orientation: expected {what} as an (N, 2) array of ideal film (x, z) mm, found shape "
            f"{arr.shape}; fix: pass camera.ideal_from_pixel(uv_px) of the matched points"
        )
    if not np.all(np.isfinite(arr)):
        bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
        raise AdjustmentError(
            f"relative_orientation: expected finite {what}, found NaN or inf in rows {bad[:10].tolist()}; fix: drop "
            "points not measured on both photos"
        )
    return arr


def _observation_cov(n: int, sigma_mm, cov_mm2) -> np.ndarray:
    """(N, 2, 2, 2) covariance per point, photo, (x, z) x (x, z)."""
    if cov_mm2 is not None:
        cov = np.asarray(cov_mm2, dtype=float)
        what = "cov_mm2"
    else:
        sig = np.broadcast_to(np.asarray(sigma_mm, dtype=float), (n, 2, 2)) if np.ndim(sigma_mm) in (0, 3) else None
        if sig is None or not np.all(np.isfinite(sig)) or np.any(sig <= 0):
            raise AdjustmentError(
                f"relative_orientation: expected sigma_mm a positive scalar or ({n}, 2, 2) (point, photo, x/z), found "
                f"{np.shape(sigma_mm)}; fix: pass the film measurement standard deviations in mm"
            )
        cov = np.zeros((n, 2, 2, 2))
        cov[..., 0, 0], cov[..., 1, 1] = sig[..., 0] ** 2, sig[..., 1] ** 2
        what = "sigma_mm"
    return checked_covariances(cov, (n, 2, 2, 2), "relative_orientation", what, "point and photo (2 x 2 film)")


def _initial_parameters(
    film1_mm: np.ndarray, film2_mm: np.ndarray, c1_mm: float, c2_mm: float, threshold_normalised: float
) -> tuple[np.ndarray, np.ndarray]:
    """Five-point RANSAC start: ((5,) parameters_rad, (N,) inlier mask)."""
    # OpenCV's frame is CV_FROM_CAM @ camera frame: (x, -c, z) -> (x, -z, c), normalised (x / c, -z / c).
    n1 = np.column_stack([film1_mm[:, 0], -film1_mm[:, 1]]) / c1_mm
    n2 = np.column_stack([film2_mm[:, 0], -film2_mm[:, 1]]) / c2_mm
    no_matrix = (
        f"relative_orientation: expected the five-point solver to find an essential matrix for {len(n1)} points, "
        "found {}; fix: check the correspondences (same point order on both photos), that the photos were taken "
        "from two stations (a base) and that the points are not all on a line"
    )
    try:
        e, mask = cv2.findEssentialMat(
            n1, n2, cameraMatrix=np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=threshold_normalised
        )
    except cv2.error as exc:  # its polynomial solver asserts on exactly degenerate data (e.g. a zero base)
        raise AdjustmentError(no_matrix.format("a degenerate system (OpenCV: solvePoly failed)")) from exc
    if e is None or e.shape[0] < 3 or mask is None:
        raise AdjustmentError(no_matrix.format("none"))
    best = None
    for k in range(e.shape[0] // 3):  # findEssentialMat stacks several solutions when it cannot choose
        count, r_cv, t_cv, m = cv2.recoverPose(e[3 * k : 3 * k + 3], n1, n2, cameraMatrix=np.eye(3), mask=mask.copy())
        if best is None or count > best[0]:
            best = (count, r_cv, t_cv.ravel(), m.ravel() > 0)
    count, r_cv, t_cv, inliers = best
    if count < N_PARAMETERS:
        raise AdjustmentError(
            f"relative_orientation: expected at least {N_PARAMETERS} points in front of both photos for the start, "
            f"found {count} of {len(n1)}: wrong correspondences, a zero base (one station) or a threshold below the "
            "noise; fix: check the correspondences and the stations, or raise ransac_threshold_mm"
        )
    # p_cv2 = R p_cv1 + t with p_cv = CV_FROM_CAM p_cam and p_cam2 = cam2_from_model (p_model - b), p_cam1 = p_model.
    cam2_from_model = CV_FROM_CAM @ r_cv @ CV_FROM_CAM
    b = -cam2_from_model.T @ CV_FROM_CAM @ t_cv
    angles = np.radians(rotation_deg_from(cam2_from_model))
    az, el = math.atan2(b[1], b[0]), math.atan2(b[2], math.hypot(b[0], b[1]))
    return np.array([*angles, az, el]), inliers


def _check_conditioning(normal: np.ndarray, n: int) -> None:
    d = np.sqrt(np.diag(normal))
    cond = np.linalg.cond(normal / np.outer(d, d)) if np.all(d > 0) else math.inf
    if not cond < _MAX_CONDITION:
        raise AdjustmentError(
            f"relative_orientation: expected the five orientation parameters to be determined by the {n} points, "
            f"found the normal equations singular (correlation condition number {cond:.3g}): a degenerate "
            "configuration -- zero base, all points on a line, or on a critical surface; fix: add points spread "
            "over the format and in depth, and make sure the photos were taken from two stations"
        )


def relative_orientation(
    film1_mm,
    film2_mm,
    camera1: CameraModel,
    camera2: CameraModel | None = None,
    sigma_mm: np.ndarray | float = 1.0,
    cov_mm2: np.ndarray | None = None,
    base_length_m: float = 1.0,
    ransac_threshold_mm: float | None = None,
    iterations: int = 30,
    tol_rad: float = 1e-12,
) -> RelativeOrientation:
    """Relative orientation of photo 2 to photo 1 from N >= 6 corresponding points.

    film1_mm, film2_mm: (N, 2) ideal film (x, z) in mm, distortion already removed (camera.ideal_from_pixel).
    camera1, camera2: the photos' interior orientations (camera2 defaults to camera1); only the principal
    distances enter, since ideal film coordinates are already reduced to the principal point.
    Weights: cov_mm2 (N, 2, 2, 2) per point, photo, 2 x 2 film covariance (the detector's), else sigma_mm a scalar
    or (N, 2, 2) standard deviations. With the default 1 mm (unit weight) the a-priori covariances assume 1 mm
    film errors and only the a-posteriori ones (cov_rad2, model_cov_m2) are meaningful; those do not depend on
    the weights' overall scale. base_length_m: the model scale.
    ransac_threshold_mm: epipolar distance on the film beyond which the start's RANSAC calls a point an outlier
    (default 1e-3 of the principal distance); only the start uses it.
    """
    f1, f2 = _film(film1_mm, "film1_mm"), _film(film2_mm, "film2_mm")
    camera2 = camera1 if camera2 is None else camera2
    n = len(f1)
    if len(f2) != n:
        raise AdjustmentError(
            f"relative_orientation: expected the same number of points on both photos, found {n} and {len(f2)}; "
            "fix: pass only points measured on both, in the same order"
        )
    if n < MIN_POINTS:
        raise AdjustmentError(
            f"relative_orientation: expected at least {MIN_POINTS} corresponding points (5 fix the orientation, "
            f"the 6th gives the redundancy for sigma0), found {n}; fix: measure more points common to both photos"
        )
    if not (math.isfinite(base_length_m) and base_length_m > 0):
        raise AdjustmentError(
            f"relative_orientation: expected base_length_m > 0, found {base_length_m}; fix: give the model scale"
        )
    cov = _observation_cov(n, sigma_mm, cov_mm2)
    q = np.zeros((n, 4, 4))
    q[:, :2, :2], q[:, 2:, 2:] = cov[:, 0], cov[:, 1]
    c1, c2 = camera1.principal_distance_mm, camera2.principal_distance_mm
    c_mean = 0.5 * (c1 + c2)
    threshold = _RANSAC_THRESHOLD_NORMALISED if ransac_threshold_mm is None else ransac_threshold_mm / c_mean
    x, inliers = _initial_parameters(f1, f2, c1, c2, threshold)

    obs = np.concatenate([f1, f2], axis=1)
    lin = obs.copy()  # linearisation point: observations + corrections
    for it in range(1, iterations + 1):
        f, a, b = coplanarity_condition(lin[:, :2], lin[:, 2:], c1, c2, x, base_length_m)
        w = f + np.einsum("ni,ni->n", b, obs - lin)
        qww = np.einsum("ni,nij,nj->n", b, q, b)
        normal = np.einsum("ni,nj,n->ij", a, a, 1.0 / qww)
        if it == 1:
            _check_conditioning(normal, n)
        dx = -np.linalg.solve(normal, a.T @ (w / qww))
        k = -(a @ dx + w) / qww
        x = x + dx
        lin = obs + np.einsum("nij,nj,n->ni", q, b, k)
        if np.abs(dx).max() < tol_rad:
            break
    else:
        raise AdjustmentError(
            f"relative_orientation: expected the coplanarity adjustment to converge within {iterations} iterations, "
            f"found the last step {np.abs(dx).max():.3g} rad; fix: check the correspondences for gross errors"
        )
    f, a, b = coplanarity_condition(lin[:, :2], lin[:, 2:], c1, c2, x, base_length_m)
    w = f + np.einsum("ni,ni->n", b, obs - lin)
    qww = np.einsum("ni,nij,nj->n", b, q, b)
    normal = np.einsum("ni,nj,n->ij", a, a, 1.0 / qww)
    _check_conditioning(normal, n)
    cov_x = np.linalg.inv(normal)
    k = -w / qww
    v = np.einsum("nij,nj,n->ni", q, b, k)
    redundancy = n - N_PARAMETERS

    cam2_from_model = cam_from_object(np.degrees(x[:3]))
    base_m = base_length_m * base_direction(x[3], x[4])
    y_parallax = y_parallax_mm(f1, f2, c1, c2, cam2_from_model, base_m)
    e1, e2 = _exposures(camera1, camera2, cam2_from_model, base_m)
    inter = intersect_lsq([e1, e2], np.stack([f1, f2], axis=1), cov_mm2=cov)
    own_cov, gain_x = _model_point_covariance(e1, e2, inter.points_m, x, q)
    return RelativeOrientation(
        camera1=camera1,
        camera2=camera2,
        cam2_from_model=cam2_from_model,
        base_m=base_m,
        parameters_rad=x,
        cov_prior_rad2=cov_x,
        sigma0=float(np.sqrt(np.sum(k * k * qww) / redundancy)),
        redundancy=redundancy,
        y_parallax_mm=y_parallax,
        corrections_mm=v.reshape(n, 2, 2),
        model_points_m=inter.points_m,
        model_cov_prior_m2=own_cov + gain_x @ cov_x @ gain_x.transpose(0, 2, 1),
        model_own_cov_prior_m2=own_cov,
        model_gain_m_per_rad=gain_x,
        inliers=inliers,
        iterations=it,
    )


def _model_point_covariance(e1, e2, points_m, x, q) -> tuple[np.ndarray, np.ndarray]:
    """The two terms of the covariance of the intersected points X_j = g(l_j, x(l)), l all observations, x the
    orientation: (N, 3, 3) G_l Q_j G_l^T (the point's own observations) and (N, 3, 5) G_x (the gain of the
    orientation's error, common to all points).

    dX_j/dl_i = G_l delta_ij + G_x D_i with G_l = N_j^-1 A_j^T W_j (the intersection's gain), G_x = -G_l H_j (H_j:
    d film / d x at fixed X) and D_i = -cov_x a_i b_i^T / qww_i (the Gauss-Helmert estimate's dependence on point
    i's observations). Summed over i, with sum_i D_i Q_i D_i^T = cov_x, that is G_l Q_j G_l^T + G_x cov_x G_x^T
    plus a cross term G_l Q_j D_j^T G_x^T and its transpose -- which vanishes: G_l Q_j b_j = N_j^-1 A_j^T b_j and
    A_j^T b_j = dF_j/dX_j = 0, since moving the object point keeps its two rays coplanar. A point's own
    observations and the orientation are therefore uncorrelated to first order, and only the two terms remain.
    Between two points j != k the same argument leaves G_x,j cov_x G_x,k^T alone.
    """
    n = len(points_m)
    rot, d_rot = rotation_derivatives(*x[:3])
    d_b = np.linalg.norm(e2.position_m) * base_derivatives(x[3], x[4])
    jac1, jac2 = e1.film_jacobian_mm_per_m(points_m), e2.film_jacobian_mm_per_m(points_m)
    d_cam2 = jac2 @ rot.T  # d film2 / d camera-frame point: film_jacobian = d_cam @ R2
    rel = points_m - e2.position_m
    h = np.zeros((n, 4, N_PARAMETERS))
    for k in range(3):
        h[:, 2:, k] = np.einsum("nij,nj->ni", d_cam2, rel @ d_rot[k].T)
    h[:, 2:, 3:] = -jac2 @ d_b.T  # moving the station moves the image opposite to moving the point
    jac = np.concatenate([jac1, jac2], axis=1)  # (N, 4, 3)
    atw = np.einsum("nki,nkl->nil", jac, np.linalg.inv(q))
    gain = np.linalg.solve(np.einsum("nil,nlj->nij", atw, jac), atw)  # G_l (N, 3, 4)
    g_x = -gain @ h  # (N, 3, 5)
    return gain @ q @ gain.transpose(0, 2, 1), g_x
