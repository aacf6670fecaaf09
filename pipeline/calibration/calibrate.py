"""A calibration network from measured photos: the self-calibrating bundle with the rejection of gross errors one
image point at a time, and the check points' measured errors against the accuracy the adjustment predicts for
them. Pure: the photos stage hands in the detections and writes what comes out.

Check points are free points of the bundle (intersected from every photo that sees them); their given coordinates
stay out of it, so the difference to them is an independent test of the adjustment's covariance. Their predicted
covariance is the bundle's at sigma0_hat (plus the survey's own sigma), so the RMSE / predicted ratio is
F(nu, r)-distributed when the model holds: nu from the check points' joint covariance (Satterthwaite), r the
bundle's redundancy.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..adjustment.self_calibration import (
    INTRINSICS,
    Estimate,
    Network,
    SelfCalibration,
    adjust_self_calibration,
)
from ..adjustment.statistical_tests import VarianceFactorTest, chi2_variance_test
from ..compare.statistics import quadratic_form_dof, ratio_interval, ratio_p_value
from ..errors import AdjustmentError
from .field import PhotoPoints, TestField

# The config's names of the free parameters, as INTRINSICS positions.
FREE_COLUMNS = {"c": (0,), "pp": (1, 2), "k1": (3,), "k2": (4,), "p1": (5,), "p2": (6,), "k3": (7,), "b1": (8,),
                "k4": (9,), "k5": (10,), "k6": (11,)}  # fmt: skip
# More rejections than this share of the image points say the model (or the board's geometry), not the points, is
# wrong: the rejection stops there and the report shows the residuals as they are.
MAX_REJECTED_SHARE = 0.05
# The image sigma's variance-component iteration: it converges in two or three steps; 0.1 % is far below its own
# sampling error (sqrt(1 / (2 r)), 2 % at r = 1,000).
VARIANCE_COMPONENT_ITERATIONS, VARIANCE_COMPONENT_TOL = 10, 1e-3


def free_mask(names) -> np.ndarray:
    """(12,) bool over INTRINSICS from the config's names (c, pp, k1, k2, k3, p1, p2, b1, k4, k5, k6)."""
    mask = np.zeros(len(INTRINSICS), dtype=bool)
    for n in names:
        mask[list(FREE_COLUMNS[n])] = True
    return mask


@dataclass(frozen=True)
class CheckStatistics:
    """The check points' errors against their prediction, per axis (X, Y, Z of the results' frame).

    point: (n,) TestField positions; error_m: (n, 3) adjusted - given; sigma_m: (n, 3) predicted standard
    deviation of each error; rmse_m, predicted_m: (3,) sqrt(mean e^2), sqrt(mean sigma^2); ratio: (3,) their
    quotient; nu: (3,) Satterthwaite degrees of freedom of the sum of squares; lo, hi: (3,) the ratio's 95 %
    interval under the model (F(nu, r)); p: (3,) two-sided p-values.
    """

    point: np.ndarray
    error_m: np.ndarray
    sigma_m: np.ndarray
    rmse_m: np.ndarray
    predicted_m: np.ndarray
    ratio: np.ndarray
    nu: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    p: np.ndarray

    @property
    def inside(self) -> np.ndarray:
        """(3,) bool: the ratio inside its 95 % interval."""
        return (self.lo <= self.ratio) & (self.ratio <= self.hi)


@dataclass(frozen=True)
class Calibration:
    """The outcome. result: the last adjustment; network: its image points (rejected ones removed); rejected:
    (R,) positions in `all_points` of the rejected image points, in the order they went; rejected_tau: (R,) each
    one's standardized residual when it went; all_points: the network before rejection; field_points: (N_net,)
    TestField positions of the network's points; check: the check-point statistics (None without check points);
    variance_test: sigma0_hat^2 against the a-priori sigma (None when none was given)."""

    result: SelfCalibration
    network: Network
    rejected: np.ndarray
    rejected_tau: np.ndarray
    all_points: Network
    field_points: np.ndarray
    check: CheckStatistics | None
    variance_test: VarianceFactorTest | None


def build_network(
    field: TestField, photos: list[PhotoPoints], sigma_px: float
) -> tuple[Network, np.ndarray, np.ndarray]:
    """The network over the field points the photos see: (network, field positions of its points (N_net,),
    is-check (N_net,)). A check point seen in fewer than two photos cannot be intersected and is left out."""
    seen = np.zeros(len(field.ids), dtype=int)
    for p in photos:
        seen[np.unique(p.ids)] += 1
    use = (seen >= 1) & (~field.check | (seen >= 2))
    field_points = np.flatnonzero(use)
    local = np.full(len(field.ids), -1)
    local[field_points] = np.arange(len(field_points))
    photo, point, uv = [], [], []
    for i, p in enumerate(photos):
        ok = use[p.ids]
        photo.append(np.full(int(ok.sum()), i)), point.append(local[p.ids[ok]]), uv.append(p.uv_px[ok])
    sigma = np.repeat(field.sigma_m[field_points, None], 3, axis=1)
    is_check = field.check[field_points]
    sigma[is_check] = np.inf
    net = Network(
        camera_of_photo=np.array([p.camera for p in photos]),
        station_of_photo=np.array([p.station for p in photos]),
        member_of_photo=np.array([p.member for p in photos]),
        photo=np.concatenate(photo),
        point=np.concatenate(point),
        uv_px=np.concatenate(uv),
        sigma_px=sigma_px,
        points_m=field.world_m[field_points],
        point_sigma_m=sigma,
    )
    return net, field_points, is_check


def _tau(sc: SelfCalibration) -> np.ndarray:
    """(M,) the larger |standardized residual| of each image point's two coordinates, v / (sigma0_hat sigma
    sqrt(r)), NaN where an observation has no redundancy."""
    r = sc.redundancy_px
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.abs(sc.residuals_px) / (sc.sigma0_hat * sc.sigma_px * np.sqrt(r))
    t[r < 1e-9] = np.nan
    return np.nanmax(np.where(np.isnan(t), -np.inf, t), axis=1)


def _adjusted(net: Network, est: Estimate, free: np.ndarray, estimate_sigma: bool) -> SelfCalibration:
    """The adjustment, and with weighted control and no a-priori image sigma, the image sigma estimated from the
    image residuals' own redundancy (a variance component, Foerstner's iteration): their weights relative to the
    control's are then right, which the covariance of the check points depends on."""
    sc = adjust_self_calibration(net, est, free)
    for _ in range(VARIANCE_COMPONENT_ITERATIONS if estimate_sigma else 0):
        r_image = float(sc.redundancy_px.sum())
        if r_image < 1:
            break
        sigma = sc.sigma_px * float(np.sqrt(np.sum((sc.residuals_px / sc.sigma_px) ** 2) / r_image))
        if abs(sigma / sc.sigma_px - 1) < VARIANCE_COMPONENT_TOL:
            break
        net = dataclasses.replace(net, sigma_px=sigma)
        sc = adjust_self_calibration(net, sc.estimate, free)
    return sc


def _removable(net: Network, keep: np.ndarray, i: int, min_points: int) -> bool:
    """Whether dropping image point i leaves its photo at least min_points points and a free point two rays."""
    photo, point = net.photo[i], net.point[i]
    if int((keep & (net.photo == photo)).sum()) - 1 < min_points:
        return False
    if np.isinf(net.point_sigma_m[point]).any():
        return int((keep & (net.point == point)).sum()) - 1 >= 2
    return True


def calibrate(
    field: TestField,
    photos: list[PhotoPoints],
    start: Estimate,
    free: np.ndarray,
    *,
    sigma_px: float | None,
    rejection_k: float,
    min_points: int,
) -> Calibration:
    """Adjust, then drop the image point with the largest standardized residual above rejection_k and adjust
    again, until none is above it (or MAX_REJECTED_SHARE went). free: (C, 12) bool. sigma_px: the a-priori sigma
    of an image coordinate for the variance test (None: not tested; the image sigma is then estimated from the
    image residuals when the control is weighted, and 1 px otherwise, which only scales sigma0_hat)."""
    net, field_points, is_check = build_network(field, photos, 1.0 if sigma_px is None else sigma_px)
    est = Estimate(
        start.intrinsics, start.station_rvec, start.station_tvec, start.member_rvec, start.member_tvec,
        start.points_m[field_points],
    )  # fmt: skip
    keep = np.ones(len(net.photo), dtype=bool)
    cap = math.floor(MAX_REJECTED_SHARE * len(net.photo))
    rejected, taus = [], []
    estimate_sigma = sigma_px is None and bool(net.weighted.any())
    while True:
        sc = _adjusted(net.kept(keep), est, free, estimate_sigma)
        net = dataclasses.replace(net, sigma_px=sc.sigma_px)
        est = sc.estimate
        tau = np.full(len(net.photo), np.nan)
        tau[keep] = _tau(sc)
        if len(rejected) >= cap:
            break
        order = np.argsort(-np.nan_to_num(tau, nan=-1.0))
        pick = next((int(i) for i in order if tau[i] > rejection_k and _removable(net, keep, int(i), min_points)), None)
        if pick is None:
            break
        keep[pick] = False
        rejected.append(pick), taus.append(float(tau[pick]))
    check = check_statistics(sc, field, field_points, is_check)
    test = None if sigma_px is None else chi2_variance_test(sc.sigma0_hat**2, sc.redundancy, 1.0)
    return Calibration(
        sc, net.kept(keep), np.array(rejected, dtype=int), np.array(taus), net, field_points, check, test
    )


def check_statistics(
    sc: SelfCalibration, field: TestField, field_points: np.ndarray, is_check: np.ndarray
) -> CheckStatistics | None:
    """The check points' errors in the field's frame against their predicted covariance (None without any)."""
    local = np.flatnonzero(is_check)
    if local.size == 0:
        return None
    rot = field.object_from_world
    cols = sc.layout.points[local]  # (n, 3)
    cov_world = sc.block(cols.ravel())  # (3n, 3n)
    big = np.kron(np.eye(local.size), rot)
    cov = big @ cov_world @ big.T
    survey = field.sigma_m[field_points[local]]
    cov = cov + np.diag(np.repeat(survey**2, 3))
    err = (sc.estimate.points_m[local] - field.world_m[field_points[local]]) @ rot.T
    var = np.diag(cov).reshape(-1, 3)
    rmse = np.sqrt(np.mean(err**2, axis=0))
    pred = np.sqrt(np.mean(var, axis=0))
    if np.any(pred <= 0):
        raise AdjustmentError("check points: a predicted sigma is zero; fix: check points must be free points")
    nu = np.array([quadratic_form_dof(cov[a::3, a::3]) for a in range(3)])
    ratio = rmse / pred
    lo, hi = ratio_interval(nu, nu_sigma=sc.redundancy)
    p = ratio_p_value(ratio, nu, nu_sigma=sc.redundancy)
    return CheckStatistics(field_points[local], err, np.sqrt(var), rmse, pred, ratio, nu, lo, hi, p)


__all__ = ["Calibration", "CheckStatistics", "build_network", "calibrate", "check_statistics", "free_mask"]
