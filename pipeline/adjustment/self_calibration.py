"""Self-calibrating bundle adjustment of photographs of a test field: interior orientation per camera, exterior
orientation per photo (or per station of a rigid rig), and the field's free points, in one least-squares
adjustment of the image coordinates in pixels. Pure numpy/scipy/OpenCV, no I/O.

Frames: the right-handed world of OpenCV (a board's own frame, or `frames.WORLD_FROM_OBJECT @ P_object` for a
surveyed field); poses are OpenCV's (rvec, tvec), cam_cv = R(rvec) P_world + tvec.

Interior orientation per camera, `INTRINSICS`: c_px (principal distance in pixels, = fy), cx_px, cy_px (principal
point, OpenCV pixels), k1 k2 p1 p2 k3 (Brown–Conrady in OpenCV's normalised coordinates), b1 (affinity: fx =
c_px (1 + b1)) and k4 k5 k6 (OpenCV's rational model: the radial factor's denominator, for wide-angle lenses).
`camera.model.CameraModel.from_opencv` turns them into this package's camera model when k4-k6 are zero (it has no
rational terms); b2 (a skew) is not adjusted, because OpenCV's projection, whose Jacobians this module uses, has
none.

Rig: photo p is member k of station s. Member 0 is the station's own pose; member k > 0 sits at a relative pose
(r_k, t_k), the same at every station: R_p = R_k R_s, t_p = R_k t_s + t_k (cv2.composeRT, which gives the chain
rule's Jacobians). Without a rig every photo is its own station.

Points: each coordinate fixed (sigma 0: the control of a board), weighted (a surveyed coordinate with its sigma,
as a pseudo-observation) or free (inf: check and tie points, intersected from the photos).

Solver: Levenberg–Marquardt on the dense normal equations (the unknowns of a calibration network are hundreds to
a few thousand; MAX_UNKNOWNS bounds them), stopping when every step is below `tol` times its unknown's
conditional standard deviation. Observations are weighted 1 / sigma_px^2, so sigma0_hat is in the unit of
sigma_px's scale: with sigma_px = 1 it is the reprojection error's standard deviation in pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import linalg, sparse

from ..errors import AdjustmentError

INTRINSICS = ("c_px", "cx_px", "cy_px", "k1", "k2", "p1", "p2", "k3", "b1", "k4", "k5", "k6")
N_INTRINSICS = len(INTRINSICS)
# A dense normal matrix of this order takes 200 MB and a few seconds to factor on two cores: beyond it the network
# is a mapping job, not a calibration, and wants a sparse (Schur) solver.
MAX_UNKNOWNS = 5000
_LAMBDA_FIRST, _LAMBDA_UP, _LAMBDA_DOWN, _LAMBDA_MAX = 1e-6, 10.0, 10.0, 1e10
# A scaled normal matrix whose eigenvalues span more than this has a direction the data do not determine (double
# precision leaves ~1e-16; a calibration's strongest correlations, k2-k3 at r = 0.999, give ~1e-6).
_RCOND_MIN = 1e-12
# Damping (relative to the diagonal) below which a step is the Gauss-Newton step to 0.1 %.
_LAMBDA_CONVERGED = 1e-3


def opencv_intrinsics(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(12,) INTRINSICS -> (K (3, 3), dist (8,) k1 k2 p1 p2 k3 k4 k5 k6) in OpenCV's convention (with k4-k6 zero,
    the rational model is the 5-coefficient one exactly)."""
    c, cx, cy, k1, k2, p1, p2, k3, b1, k4, k5, k6 = theta
    k = np.array([[c * (1.0 + b1), 0.0, cx], [0.0, c, cy], [0.0, 0.0, 1.0]])
    return k, np.array([k1, k2, p1, p2, k3, k4, k5, k6])


def short_dist(dist: np.ndarray) -> np.ndarray:
    """OpenCV's distortion vector as short as it is exact: 5 coefficients without rational terms, else 8."""
    d = np.asarray(dist, dtype=float).ravel()
    return d[:5] if not np.any(d[5:8]) else d[:8]


def intrinsics_from_opencv(k_matrix: np.ndarray, dist) -> np.ndarray:
    """Inverse of `opencv_intrinsics`: K (3, 3) without skew, dist (up to 8 coefficients, zero-padded) -> (12,)."""
    d = np.zeros(8)
    given = np.asarray(dist, dtype=float).ravel()[:8]
    d[: given.size] = given
    fx, fy = k_matrix[0, 0], k_matrix[1, 1]
    return np.array([fy, k_matrix[0, 2], k_matrix[1, 2], *d[:5], fx / fy - 1.0, *d[5:8]])


@dataclass(frozen=True)
class Network:
    """The observations and the structure of a calibration network.

    camera_of_photo, station_of_photo, member_of_photo: (P,) int (camera 0..C-1, station 0..S-1, rig member 0..K-1);
    photo, point: (M,) int per image point; uv_px: (M, 2) measured pixels; sigma_px: a-priori sigma of one image
    coordinate; point_sigma_m: (N, 3) per coordinate, 0 fixed, inf free, else the sigma of its given value;
    points_m: (N, 3) the given coordinates (start values for free ones), world frame.
    """

    camera_of_photo: np.ndarray
    station_of_photo: np.ndarray
    member_of_photo: np.ndarray
    photo: np.ndarray
    point: np.ndarray
    uv_px: np.ndarray
    sigma_px: float
    points_m: np.ndarray
    point_sigma_m: np.ndarray

    @property
    def n_photos(self) -> int:
        return len(self.camera_of_photo)

    @property
    def n_cameras(self) -> int:
        return int(self.camera_of_photo.max()) + 1

    @property
    def n_stations(self) -> int:
        return int(self.station_of_photo.max()) + 1

    @property
    def n_members(self) -> int:
        return int(self.member_of_photo.max()) + 1

    @property
    def weighted(self) -> np.ndarray:
        """(N, 3) bool: the point coordinates that enter as weighted pseudo-observations."""
        return np.isfinite(self.point_sigma_m) & (self.point_sigma_m > 0)

    def kept(self, keep: np.ndarray) -> Network:
        """The same network with only the image points where keep (M,) is True."""
        return Network(
            self.camera_of_photo, self.station_of_photo, self.member_of_photo, self.photo[keep], self.point[keep],
            self.uv_px[keep], self.sigma_px, self.points_m, self.point_sigma_m,
        )  # fmt: skip


@dataclass(frozen=True)
class Estimate:
    """Values of every unknown. intrinsics: (C, 12) INTRINSICS; station_rvec, station_tvec: (S, 3);
    member_rvec, member_tvec: (K, 3) with member 0 the identity; points_m: (N, 3)."""

    intrinsics: np.ndarray
    station_rvec: np.ndarray
    station_tvec: np.ndarray
    member_rvec: np.ndarray
    member_tvec: np.ndarray
    points_m: np.ndarray

    def photo_pose(self, station: int, member: int) -> tuple[np.ndarray, np.ndarray]:
        """(rvec (3,), tvec (3,)) of the photo that is `member` at `station`."""
        rs, ts = self.station_rvec[station], self.station_tvec[station]
        if member == 0:
            return rs.copy(), ts.copy()
        r, t = cv2.composeRT(rs, ts, self.member_rvec[member], self.member_tvec[member])[:2]
        return r.ravel(), t.ravel()


@dataclass(frozen=True)
class Layout:
    """Where each unknown sits in the parameter vector: index arrays of -1 (not adjusted) or the column."""

    intrinsics: np.ndarray  # (C, 12)
    station: np.ndarray  # (S, 6) rvec then tvec
    member: np.ndarray  # (K, 6); row 0 all -1
    points: np.ndarray  # (N, 3)
    n: int

    @classmethod
    def of(cls, net: Network, free_intrinsics: np.ndarray) -> Layout:
        counter = iter(range(10**9))

        def columns(mask: np.ndarray) -> np.ndarray:
            out = np.full(mask.shape, -1, dtype=int)
            flat = out.reshape(-1)
            for i in np.flatnonzero(mask.reshape(-1)):
                flat[i] = next(counter)
            return out

        intr = columns(np.asarray(free_intrinsics, dtype=bool))
        station = columns(np.ones((net.n_stations, 6), dtype=bool))
        member_mask = np.ones((net.n_members, 6), dtype=bool)
        member_mask[0] = False
        member = columns(member_mask)
        points = columns(net.point_sigma_m != 0)
        return cls(intr, station, member, points, next(counter))


@dataclass(frozen=True)
class SelfCalibration:
    """The adjusted network.

    estimate: the adjusted values; cov: (n, n) a-posteriori covariance sigma0_hat^2 N^-1 of the unknowns, ordered
    by `layout`; residuals_px: (M, 2) measured - adjusted pixels; redundancy_px: (M, 2) each coordinate's
    redundancy number; sigma0_hat: a-posteriori sigma of unit weight (sigma_px's unit); redundancy: 2M + weighted
    coordinates - unknowns; iterations: Gauss–Newton steps taken; control_residuals_m: (N, 3) given - adjusted.
    """

    estimate: Estimate
    layout: Layout
    cov: np.ndarray
    residuals_px: np.ndarray
    redundancy_px: np.ndarray
    sigma0_hat: float
    sigma_px: float
    redundancy: int
    iterations: int
    control_residuals_m: np.ndarray

    def block(self, columns: np.ndarray) -> np.ndarray:
        """(k, k) covariance of the unknowns at `columns` (k,) (-1 entries give zero rows and columns)."""
        c = np.asarray(columns).ravel()
        ok = c >= 0
        out = np.zeros((c.size, c.size))
        out[np.ix_(ok, ok)] = self.cov[np.ix_(c[ok], c[ok])]
        return out

    def intrinsics_cov(self, camera: int) -> np.ndarray:
        """(12, 12) covariance of a camera's INTRINSICS (zero where fixed)."""
        return self.block(self.layout.intrinsics[camera])

    def point_cov_m2(self, point: int) -> np.ndarray:
        """(3, 3) covariance of a point's adjusted coordinates (zero where fixed)."""
        return self.block(self.layout.points[point])

    @property
    def rms_px(self) -> float:
        """Root mean square of the image residuals per coordinate, pixels."""
        return float(np.sqrt(np.mean(self.residuals_px**2)))


def _pose_jacobians(est: Estimate, station: int, member: int):
    """(rvec, tvec, d(r, t)_photo / d(r, t)_station (6, 6), d(r, t)_photo / d(r, t)_member (6, 6) or None)."""
    rs, ts = est.station_rvec[station], est.station_tvec[station]
    if member == 0:
        return rs, ts, np.eye(6), None
    r, t, dr_dr1, dr_dt1, dr_dr2, dr_dt2, dt_dr1, dt_dt1, dt_dr2, dt_dt2 = cv2.composeRT(
        rs, ts, est.member_rvec[member], est.member_tvec[member]
    )
    d_station = np.block([[dr_dr1, dr_dt1], [dt_dr1, dt_dt1]])
    d_member = np.block([[dr_dr2, dr_dt2], [dt_dr2, dt_dt2]])
    return r.ravel(), t.ravel(), d_station, d_member


def intrinsics_columns(jac: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """(n, 2, 12) d uv / d INTRINSICS from cv2.projectPoints' Jacobian (n, 2, 18) with an 8-coefficient dist: its
    columns are rvec, tvec, fx, fy, cx, cy, k1 k2 p1 p2 k3 k4 k5 k6, and fx = c (1 + b1), fy = c."""
    j_fx, j_fy = jac[:, :, 6], jac[:, :, 7]
    return np.concatenate(
        [(j_fx * (1.0 + theta[8]) + j_fy)[..., None], jac[:, :, 8:10], jac[:, :, 10:15], (j_fx * theta[0])[..., None],
         jac[:, :, 15:18]],
        axis=2,
    )  # fmt: skip


def projection_blocks(est: Estimate, lay: Layout, station: int, member: int, camera: int, points_m: np.ndarray):
    """The images of world points (n, 3) in the photo that is `member` at `station`, taken with `camera`, and
    their Jacobian in blocks: (uv (n, 2), [(block (n, 2, q), columns (q,))] over the photo's pose, the rig member
    and the camera's INTRINSICS, d uv / d P (n, 2, 3)). A column of -1 is an unknown held fixed."""
    r, t, d_station, d_member = _pose_jacobians(est, station, member)
    km, dist = opencv_intrinsics(est.intrinsics[camera])
    uv, jac = cv2.projectPoints(points_m, r, t, km, dist)
    jac = jac.reshape(len(points_m), 2, -1)
    j_rt = jac[:, :, :6]
    blocks = [(j_rt @ d_station, lay.station[station])]
    if d_member is not None:
        blocks.append((j_rt @ d_member, lay.member[member]))
    blocks.append((intrinsics_columns(jac, est.intrinsics[camera]), lay.intrinsics[camera]))
    j_pt = jac[:, :, 3:6] @ cv2.Rodrigues(r)[0]  # d cam / d P = R
    return uv.reshape(-1, 2), blocks, j_pt


def _linearise(net: Network, est: Estimate, lay: Layout, jacobians: bool):
    """Whitened residuals (2M + W,) (measured - model) / sigma and, when asked, their Jacobian d model / d x / sigma
    as a sparse (2M + W, n) matrix. W: the weighted point coordinates. Rows of image point i: 2i, 2i + 1."""
    m = len(net.photo)
    res = np.zeros((m, 2))
    rows, cols, vals = [], [], []
    for p in range(net.n_photos):
        idx = np.flatnonzero(net.photo == p)
        if idx.size == 0:
            continue
        s, k, c = net.station_of_photo[p], net.member_of_photo[p], net.camera_of_photo[p]
        uv, blocks, j_pt = projection_blocks(est, lay, s, k, c, est.points_m[net.point[idx]])
        res[idx] = net.uv_px[idx] - uv
        if not jacobians:
            continue
        row = 2 * idx[:, None] + np.arange(2)[None, :]  # (n, 2)
        for block, columns in blocks:
            use = columns >= 0
            if not use.any():
                continue
            b = block[:, :, use]
            rows.append(np.repeat(row[:, :, None], b.shape[2], axis=2).ravel())
            cols.append(np.broadcast_to(columns[use], b.shape).ravel())
            vals.append(b.ravel())
        pcols = lay.points[net.point[idx]]  # (n, 3)
        use = np.broadcast_to((pcols >= 0)[:, None, :], (len(idx), 2, 3))
        rows.append(np.broadcast_to(row[:, :, None], (len(idx), 2, 3))[use])
        cols.append(np.broadcast_to(pcols[:, None, :], (len(idx), 2, 3))[use])
        vals.append(j_pt[use])
    weighted = net.weighted
    sig = net.point_sigma_m[weighted]
    ctrl_res = (net.points_m[weighted] - est.points_m[weighted]) / sig
    whitened = np.concatenate([res.ravel() / net.sigma_px, ctrl_res])
    if not jacobians:
        return whitened, None
    n_rows = 2 * m + ctrl_res.size
    ctrl_rows = 2 * m + np.arange(ctrl_res.size)
    rows.append(ctrl_rows)
    cols.append(lay.points[weighted])
    vals.append(1.0 / sig)
    r_all, c_all, v_all = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    v_all = np.where(r_all < 2 * m, v_all / net.sigma_px, v_all)
    jac = sparse.csr_matrix((v_all, (r_all, c_all)), shape=(n_rows, lay.n))
    return whitened, jac


def _step(est: Estimate, lay: Layout, dx: np.ndarray) -> Estimate:
    def moved(values: np.ndarray, columns: np.ndarray) -> np.ndarray:
        out = values.copy()
        use = columns >= 0
        out[use] += dx[columns[use]]
        return out

    station = moved(np.hstack([est.station_rvec, est.station_tvec]), lay.station)
    member = moved(np.hstack([est.member_rvec, est.member_tvec]), lay.member)
    return Estimate(
        moved(est.intrinsics, lay.intrinsics), station[:, :3], station[:, 3:], member[:, :3], member[:, 3:],
        moved(est.points_m, lay.points),
    )  # fmt: skip


def _check(net: Network, lay: Layout) -> int:
    m = len(net.photo)
    weighted = int(net.weighted.sum())
    redundancy = 2 * m + weighted - lay.n
    if lay.n > MAX_UNKNOWNS:
        raise AdjustmentError(
            f"self-calibration: expected at most {MAX_UNKNOWNS} unknowns, found {lay.n}; fix: hold more points fixed "
            "(control), use fewer photos, or adjust the network in parts"
        )
    if redundancy < 1:
        raise AdjustmentError(
            f"self-calibration: expected more observations than unknowns, found {2 * m} image coordinates and "
            f"{weighted} weighted control coordinates for {lay.n} unknowns; fix: use more photos or fewer free "
            "parameters"
        )
    seen = np.bincount(net.photo, minlength=net.n_photos)
    if np.any(seen < 3):
        raise AdjustmentError(
            f"self-calibration: expected at least 3 image points per photo, found {int(seen.min())} in photo "
            f"{int(np.argmin(seen))}; fix: leave that photo out"
        )
    return redundancy


def adjust_self_calibration(
    net: Network, start: Estimate, free_intrinsics: np.ndarray, *, max_iterations: int = 100, tol: float = 1e-5
) -> SelfCalibration:
    """Adjust the network from `start`; free_intrinsics (C, 12) bool says which INTRINSICS each camera adjusts.

    Raises AdjustmentError for too few observations, a singular normal matrix (a datum defect, or parameters
    the photos cannot separate, named in the message) and a solve that does not converge.
    """
    lay = Layout.of(net, free_intrinsics)
    redundancy = _check(net, lay)
    est = start
    res, jac = _linearise(net, est, lay, True)
    cost = float(res @ res)
    lam = _LAMBDA_FIRST
    iterations = 0
    converged = False
    while iterations < max_iterations:
        normal = (jac.T @ jac).toarray()
        grad = jac.T @ res
        diag = np.diag(normal).copy()
        if np.any(diag <= 0):
            raise AdjustmentError(_singular_message(lay, np.flatnonzero(diag <= 0)))
        while True:
            try:
                dx = linalg.solve(normal + lam * np.diag(diag), grad, assume_a="pos")
            except (linalg.LinAlgError, ValueError):
                lam *= _LAMBDA_UP
                if lam > _LAMBDA_MAX:
                    raise AdjustmentError(_singular_message(lay, _weak_columns(normal))) from None
                continue
            trial = _step(est, lay, dx)
            res_t, _ = _linearise(net, trial, lay, False)
            cost_t = float(res_t @ res_t)
            # a cost equal to rounding (1e-12 relative) is no rise: refusing it would only inflate the damping
            if np.isfinite(cost_t) and cost_t <= cost * (1.0 + 1e-12):
                break
            lam *= _LAMBDA_UP
            if lam > _LAMBDA_MAX:
                converged = True  # no step lowers the cost: the minimum within rounding
                break
        if converged:
            break
        est, iterations = trial, iterations + 1
        lam_used = lam
        res, jac = _linearise(net, est, lay, True)
        cost = float(res @ res)
        # a small step only means convergence when the damping did not make it small
        small = np.all(np.abs(dx) * np.sqrt(diag) < tol)
        lam = max(lam / _LAMBDA_DOWN, 1e-12)
        if small and lam_used <= _LAMBDA_CONVERGED:
            converged = True
            break
    if not converged:
        raise AdjustmentError(
            f"self-calibration: did not converge in {max_iterations} iterations; fix: check the start values "
            "(camera block or file), the board's dimensions, and that every photo shows the test field"
        )
    normal = (jac.T @ jac).toarray()
    # The inverse through the eigen-decomposition of the scaled normal matrix: its smallest eigenvalue tells a
    # datum defect or an inseparable parameter apart from a well-posed network before anything is inverted.
    d = 1.0 / np.sqrt(np.diag(normal))
    w, v = np.linalg.eigh(normal * np.outer(d, d))
    if w[0] <= _RCOND_MIN * w[-1]:
        raise AdjustmentError(_singular_message(lay, _weak_columns(normal)))
    q = (v / w) @ v.T * np.outer(d, d)
    sigma0_sq = cost / redundancy
    m = len(net.photo)
    # Q_vv = I - J Q J^T for whitened observations: the redundancy number of each row, computed in row chunks so
    # that J Q (rows x n) never holds more than a few MB.
    r_num = np.empty(jac.shape[0])
    for lo in range(0, jac.shape[0], 4096):
        part = jac[lo : lo + 4096]
        r_num[lo : lo + 4096] = 1.0 - np.asarray(part.multiply(part @ q).sum(axis=1)).ravel()
    return SelfCalibration(
        estimate=est,
        layout=lay,
        cov=sigma0_sq * q,
        residuals_px=res[: 2 * m].reshape(m, 2) * net.sigma_px,
        redundancy_px=np.clip(r_num[: 2 * m].reshape(m, 2), 0.0, 1.0),
        sigma0_hat=float(np.sqrt(sigma0_sq)),
        sigma_px=net.sigma_px,
        redundancy=redundancy,
        iterations=iterations,
        control_residuals_m=net.points_m - est.points_m,
    )


def _weak_columns(normal: np.ndarray) -> np.ndarray:
    """Columns of the eigenvector of the smallest eigenvalue of the scaled normal matrix that carry its weight."""
    d = np.sqrt(np.clip(np.diag(normal), 1e-300, None))
    w, v = np.linalg.eigh(normal / np.outer(d, d))
    vec = np.abs(v[:, 0])
    return np.flatnonzero(vec > 0.3 * vec.max())


def _singular_message(lay: Layout, columns: np.ndarray) -> str:
    names = []
    for c in columns[:8]:
        names.append(_column_name(lay, int(c)))
    return (
        "self-calibration: expected a normal matrix of full rank, found it singular; the photos cannot separate "
        f"{', '.join(names)}; fix: hold those parameters fixed (camera: free: [...]), add photos at other angles "
        "and rolls, or add control"
    )


def _column_name(lay: Layout, c: int) -> str:
    for what, table, labels in (
        ("camera", lay.intrinsics, INTRINSICS),
        ("station", lay.station, ("rx", "ry", "rz", "tx", "ty", "tz")),
        ("rig member", lay.member, ("rx", "ry", "rz", "tx", "ty", "tz")),
        ("point", lay.points, ("X", "Y", "Z")),
    ):
        hit = np.argwhere(table == c)
        if hit.size:
            i, j = hit[0]
            return f"{what} {i} {labels[j]}"
    return f"unknown {c}"


__all__ = [
    "INTRINSICS",
    "projection_blocks",
    "Estimate",
    "Layout",
    "Network",
    "SelfCalibration",
    "adjust_self_calibration",
    "intrinsics_from_opencv",
    "opencv_intrinsics",
    "short_dist",
]
