"""The joint a-priori covariance of chosen adjusted points, from the reduced normal equations the adjustments
already solved: for points i != k, Q_ik = G_i Q_c G_k^T with G_i the point's gain on the camera (photo) block and
Q_c that block's cofactor (Q_pp = V^-1 + (W V^-1)^T S^-1 (W V^-1) of the partitioned inverse); each point's own
block is the adjustment's point_cov_prior_m2. Check points share their photos' errors, so their errors are
correlated: Table 11's interval (check_point_precision.check_point_ratios) needs this matrix for its degrees of
freedom. Pure numpy.
"""

from __future__ import annotations

import numpy as np

from ..errors import AdjustmentError
from .bundle import Bundle
from .collinearity import N_EXTERIOR
from .independent_models import ModelAdjustment


def _assemble(gain: np.ndarray, q_c: np.ndarray, own: np.ndarray) -> np.ndarray:
    """gain (n, 3, c), q_c (c, c), own (n, 3, 3) -> (3n, 3n), point-major."""
    n = len(gain)
    g = gain.reshape(3 * n, -1)
    joint = g @ q_c @ g.T
    for i in range(n):
        joint[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = own[i]
    return 0.5 * (joint + joint.T)


def model_points_joint_cov_m2(result: ModelAdjustment, index: np.ndarray) -> np.ndarray:
    """(3n, 3n) joint a-priori covariance (m^2) of the free points result.point_ids[index] of an adjustment of
    independent models."""
    index = np.asarray(index, dtype=int)
    if result.point_gain is None or np.any(result.point_fixed[index]):
        raise AdjustmentError(
            "model_points_joint_cov_m2: expected free points of an adjustment that kept its point gains, found "
            f"{int(np.sum(result.point_fixed[index]))} fixed among the {len(index)} asked for; fix: ask for free "
            "(check) points only"
        )
    free = np.cumsum(~result.point_fixed) - 1
    gain = result.point_gain[:, free[index], :].transpose(1, 2, 0)  # (n, 3, c)
    return _assemble(gain, result.camera_cofactor, result.point_cov_prior_m2[index])


def bundle_points_joint_cov_m2(result: Bundle, index: np.ndarray) -> np.ndarray:
    """(3n, 3n) joint a-priori covariance (m^2, sigma0 = 1 against the given covariances) of the points index
    (indices into result.points_m) of a bundle adjusted with its covariance."""
    index = np.asarray(index, dtype=int)
    if result.point_gain is None:
        raise AdjustmentError(
            "bundle_points_joint_cov_m2: expected a bundle adjusted with covariance=True, found none; fix: "
            "adjust_bundle(..., covariance=True)"
        )
    yt, o_point, o_photo = result.point_gain
    n_photos = len(result.position_m)
    where = np.full(len(result.points_m), -1)
    where[index] = np.arange(len(index))
    take = where[o_point] >= 0
    gain = np.zeros((len(index), 3, n_photos, N_EXTERIOR))
    # a point's error moves opposite to its photos' through Y^T; the sign cancels in G Q G^T
    np.add.at(gain, (where[o_point[take]], slice(None), o_photo[take]), yt[take])
    return _assemble(gain.reshape(len(index), 3, -1), result.photo_cofactor_delta, result.point_cov_prior_m2[index])
