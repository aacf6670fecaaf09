"""Normal equations of a bundle with the point block eliminated (Schur complement), and the covariances that
follow from the reduced system by back-substitution. Pure numpy/scipy linear algebra, no camera model.

Unknowns: P photo blocks of k elements (k = 6 exterior elements now; interior ones would widen the block) and N
point blocks of 3. With whitened Jacobians A_a (2, k) by the photo and B_a (2, 3) by the point of observation a,

    U_j = sum_a A_a^T A_a,   V_i = sum_a B_a^T B_a (+ control weights),   W_a = A_a^T B_a,   Y_a = W_a V_i^-1,
    S = U - sum_i sum_{a, b on i} Y_a W_b^T            (the reduced photo system, dense (kP, kP)),

solved by a Jacobi-scaled dense Cholesky; then each point's step from its own 3 x 3 block. The same pairs (a, b)
of observations of one point give the covariances without any inverse of the full normal matrix:
Q_photo = S^-1, H_a = sum_b Q_{j_a j_b} Y_b, Q_point,i = V_i^-1 + sum_a Y_a^T H_a, cov(photo j_a, point i) = -H_a.

Speed: the pairs are grouped by their two photos, and each group's sum of 6 x 3 by 3 x 6 products is one matrix
product (6, 3n) @ (3n, 6) instead of n small products and a scatter; groups of equal padded size are stacked
into one np.matmul. Per-observation blocks are kept transposed, (M, 3, k) for W^T and Y^T, so that a group's
items gather as contiguous rows (np.take on axis 0, 2-4x faster than a gather across an inner axis).

A parameter held fixed has its Jacobian column zeroed and a 1 on its diagonal, which leaves its step and
covariance zero without reindexing the system.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse

from ..errors import AdjustmentError

# A pivot of the Jacobi-scaled (unit-diagonal) reduced system below this is a rank defect in all but name: the
# datum or the geometry leaves a combination of photo elements free. Well-posed bundles give pivots >~ 1e-8.
_MIN_PIVOT = 1e-12
# Groups are padded to a multiple of this many items (those with fewer keep their size) and stacked by padded
# size: one stacked matrix product per size instead of one per group, for <= 1/8 of padding.
_PAD = 8


@dataclass(frozen=True)
class Bucket:
    """Groups of one padded size n. groups: (B,) their ids; first, second: (B, n) observation indices of their
    items, padding slots repeating the group's first item; extra: (B,) padding slots per group; first_rows,
    second_rows: first and second with the padding slots set to the sentinel M (rows a scatter drops)."""

    groups: np.ndarray
    first: np.ndarray
    second: np.ndarray
    extra: np.ndarray
    first_rows: np.ndarray
    second_rows: np.ndarray


@dataclass(frozen=True)
class Groups:
    """Items (single observations, or pairs of observations of one point) grouped by their photos.

    photos: (G, 2) each group's two photos (j, l); buckets: the groups by padded size."""

    photos: np.ndarray
    buckets: tuple[Bucket, ...]

    @classmethod
    def of(cls, first: np.ndarray, second: np.ndarray, photo: np.ndarray, n_photos: int) -> Groups:
        key = photo[first] * n_photos + photo[second]
        order = np.argsort(key, kind="stable")
        key, first, second = key[order], first[order], second[order]
        starts = np.flatnonzero(np.diff(key, prepend=-1)) if len(key) else np.zeros(0, dtype=np.int64)
        photos = np.column_stack([key[starts] // n_photos, key[starts] % n_photos])
        sizes = np.diff(np.append(starts, len(key)))
        padded = np.where(sizes <= _PAD, sizes, -(-sizes // _PAD) * _PAD)
        buckets = []
        for n in np.unique(padded):
            groups = np.flatnonzero(padded == n)
            real = np.arange(n)[None, :] < sizes[groups][:, None]
            slot = np.where(real, starts[groups][:, None] + np.arange(n)[None, :], starts[groups][:, None])
            f, s = first[slot], second[slot]
            pad = len(photo)
            buckets.append(Bucket(groups, f, s, n - sizes[groups], np.where(real, f, pad), np.where(real, s, pad)))
        return cls(photos=photos, buckets=tuple(buckets))


def _group_products(groups: Groups, xt: np.ndarray, zt: np.ndarray) -> np.ndarray:
    """(G, k, k) per group sum_q xt[first_q]^T @ zt[second_q] for xt, zt (M, d, k): each group's items gathered
    as one (n d, k) block, so that its sum is one (k, n d) @ (n d, k) product; the padding's copies of the first
    item are taken off again."""
    k = xt.shape[2]
    out = np.empty((len(groups.photos), k, k))
    for b in groups.buckets:
        xs = np.take(xt, b.first, axis=0).reshape(len(b.groups), -1, k)
        zs = np.take(zt, b.second, axis=0).reshape(len(b.groups), -1, k)
        out[b.groups] = xs.transpose(0, 2, 1) @ zs
        if b.extra.any():
            first = xt[b.first[:, 0]].transpose(0, 2, 1) @ zt[b.second[:, 0]]
            out[b.groups] -= b.extra[:, None, None] * first
    return out


def _group_apply(groups: Groups, blocks: np.ndarray, yt: np.ndarray, transpose: bool) -> tuple[np.ndarray, ...]:
    """(rows (Q,), values (Q, d, k)): yt[second_q] @ blocks[g]^T for every item q of group g, to be added at rows
    first_q (blocks[g] and first/second swapped when `transpose`) -- in transposed blocks the covariance's
    H_a = sum_b Q_{j_a j_b} Y_b. Padding slots come back with the sentinel row M. yt: (M, d, k); blocks (G, k, k)."""
    d, k = yt.shape[1], yt.shape[2]
    rows, values = [np.zeros(0, dtype=np.int64)], [np.zeros((0, d, k))]
    for b in groups.buckets:
        to, frm = (b.second_rows, b.first) if transpose else (b.first_rows, b.second)
        q = blocks[b.groups]
        ys = np.take(yt, frm, axis=0).reshape(len(b.groups), -1, k)
        rows.append(to.ravel())
        values.append((ys @ (q if transpose else q.transpose(0, 2, 1))).reshape(-1, d, k))
    return np.concatenate(rows), np.concatenate(values)


def _scatter_add(target: np.ndarray, rows: np.ndarray, values: np.ndarray) -> None:
    """target[rows] += values with repeated rows summed (np.add.at's result), rows == len(target) (the padding
    sentinel) dropped, as a sparse 0/1 matrix product: ~7x faster here than sorting and np.add.reduceat over many
    short runs, 2x faster than bincounts."""
    n, q = len(target), len(rows)
    select = scipy.sparse.csr_matrix((np.ones(q), (rows, np.arange(q))), shape=(n + 1, q))
    target += (select @ values.reshape(q, -1))[:n].reshape(target.shape)


@dataclass(frozen=True)
class Structure:
    """Who observes what; fixed over the iterations. Observations are sorted by point (then photo).

    photo, point: (M,); point_starts: (N,) first observation of each point; single: each observation alone,
    grouped by photo (the diagonal blocks); pairs: every pair a < b of observations of one point, grouped by their
    photos (j_a < j_b, the off-diagonal blocks)."""

    n_photos: int
    photo: np.ndarray
    point: np.ndarray
    point_starts: np.ndarray
    single: Groups
    pairs: Groups

    @classmethod
    def of(cls, photo: np.ndarray, point: np.ndarray, n_photos: int, n_points: int) -> Structure:
        counts = np.bincount(point, minlength=n_points)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        a_parts, b_parts = [np.zeros(0, dtype=np.int64)], [np.zeros(0, dtype=np.int64)]
        for t in np.unique(counts[counts > 1]):  # a handful of track lengths: one triangle each
            first = starts[counts == t][:, None]
            ia, ib = np.triu_indices(int(t), 1)
            a_parts.append((first + ia).ravel())
            b_parts.append((first + ib).ravel())
        obs = np.arange(len(photo))
        return cls(
            n_photos=n_photos,
            photo=photo,
            point=point,
            point_starts=starts,
            single=Groups.of(obs, obs, photo, n_photos),
            pairs=Groups.of(np.concatenate(a_parts), np.concatenate(b_parts), photo, n_photos),
        )


@dataclass(frozen=True)
class NormalBlocks:
    """The blocks of one linearisation: u (P, k, k); v (N, 3, 3); wt (M, 3, k) W_a^T = B_a^T A_a per
    observation; g_photo (P, k); g_point (N, 3)."""

    u: np.ndarray
    v: np.ndarray
    wt: np.ndarray
    g_photo: np.ndarray
    g_point: np.ndarray


def normal_blocks(
    st: Structure, a_w: np.ndarray, b_w: np.ndarray, r_w: np.ndarray, point_weight: np.ndarray, point_rhs: np.ndarray
) -> NormalBlocks:
    """Blocks from whitened Jacobians a_w (M, 2, k), b_w (M, 2, 3) and residuals r_w (M, 2) (observed -
    computed), observations in st's order; point_weight (N, 3, 3) and point_rhs (N, 3) add the control's
    pseudo-observations."""
    k = a_w.shape[2]
    b_t = b_w.transpose(0, 2, 1)
    u = np.zeros((st.n_photos, k, k))
    u[st.single.photos[:, 0]] = _group_products(st.single, a_w, a_w)
    v = np.add.reduceat(b_t @ b_w, st.point_starts, axis=0) + point_weight
    g_point = np.add.reduceat((b_t @ r_w[:, :, None])[:, :, 0], st.point_starts, axis=0)
    g_obs = np.einsum("mr,mrk->mk", r_w, a_w)
    g_photo = np.stack([np.bincount(st.photo, g_obs[:, e], minlength=st.n_photos) for e in range(k)], axis=1)
    return NormalBlocks(u=u, v=v, wt=b_t @ a_w, g_photo=g_photo, g_point=g_point + point_rhs)


def inverse_point_blocks(v: np.ndarray, damping: float = 0.0) -> np.ndarray:
    """(N, 3, 3) inverses of the point blocks (diagonal scaled by 1 + damping), refusing a singular one: a point
    whose rays are (nearly) parallel, or seen once without control."""
    vd = v.copy()
    if damping:
        vd[:, [0, 1, 2], [0, 1, 2]] *= 1.0 + damping
    d = 1.0 / np.sqrt(np.einsum("nii->ni", vd))
    scaled = vd * d[:, :, None] * d[:, None, :]
    det = np.linalg.det(scaled)
    bad = np.flatnonzero(~(det > _MIN_PIVOT))
    if len(bad):
        raise AdjustmentError(
            f"bundle: expected every point determined by its rays or its control, found {len(bad)} with a singular "
            f"normal block (points {bad[:10].tolist()}; scaled determinant {det[bad[0]]:.2g}): seen on one photo, or "
            "along (nearly) parallel rays; fix: drop those points, observe them on more photos, or give them control"
        )
    return np.linalg.inv(scaled) * d[:, :, None] * d[:, None, :]


def reduced_system(st: Structure, blocks: NormalBlocks, v_inv: np.ndarray, damping: float = 0.0):
    """(S (kP, kP), rhs (kP,), Y^T (M, 3, k)) of the reduced photo system, U's diagonal scaled by 1 + damping."""
    n, k = st.n_photos, blocks.u.shape[1]
    yt = v_inv[st.point] @ blocks.wt  # Y_a^T = V_i^-1 W_a^T
    s4 = np.zeros((n, n, k, k))
    u = blocks.u.copy()
    if damping:
        u[:, np.arange(k), np.arange(k)] *= 1.0 + damping
    s4[np.arange(n), np.arange(n)] = u
    s4[st.single.photos[:, 0], st.single.photos[:, 0]] -= _group_products(st.single, yt, blocks.wt)
    if len(st.pairs.photos):
        off = _group_products(st.pairs, yt, blocks.wt)
        ja, jb = st.pairs.photos.T
        s4[ja, jb] -= off
        s4[jb, ja] -= off.transpose(0, 2, 1)
    reduced_g = (blocks.g_point[st.point][:, None, :] @ yt)[:, 0, :]  # Y_a g_point,i(a)
    rhs = blocks.g_photo.copy()
    for e in range(k):
        rhs[:, e] -= np.bincount(st.photo, reduced_g[:, e], minlength=n)
    return s4.transpose(0, 2, 1, 3).reshape(n * k, n * k), rhs.ravel(), yt


def factor(s: np.ndarray) -> tuple[tuple[np.ndarray, bool], np.ndarray]:
    """Jacobi-scaled Cholesky factor of S and the scale d (S = D^-1 L L^T D^-1, D = diag(d)), refusing a
    singular system with the reason."""
    d = 1.0 / np.sqrt(np.diag(s))
    scaled = s * d[:, None] * d[None, :]
    try:
        cho = scipy.linalg.cho_factor(scaled, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        cho = None
    pivots = np.diag(cho[0]) ** 2 if cho is not None else np.zeros(1)
    if cho is None or pivots.min() < _MIN_PIVOT:
        where = f" at photo element {int(np.argmin(pivots))}" if cho is not None else ""
        raise AdjustmentError(
            "bundle: expected the reduced photo system positive definite, found it singular (smallest scaled pivot "
            f"{pivots.min():.2g}{where}): the datum is not fixed or a photo is not determined by its points; fix: "
            "give control (>= 3 points not on a line, fixed or weighted) or hold one photo and one coordinate of a "
            "second photo's projection centre fixed, and see that every free photo observes >= 3 points not on a line"
        )
    return cho, d


def solve_steps(st: Structure, blocks: NormalBlocks, damping: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(photo step (P, k), point step (N, 3)) of one Gauss-Newton iteration, Levenberg-Marquardt damped."""
    v_inv = inverse_point_blocks(blocks.v, damping)
    s, rhs, y = reduced_system(st, blocks, v_inv, damping)
    cho, d = factor(s)
    dc = (d * scipy.linalg.cho_solve(cho, d * rhs, check_finite=False)).reshape(st.n_photos, -1)
    # V_i dp_i = g_point,i - sum_a W_a^T dc_j(a)
    back = (blocks.wt @ dc[st.photo][:, :, None])[:, :, 0]
    rhs_p = blocks.g_point - np.add.reduceat(back, st.point_starts, axis=0)
    return dc, (v_inv @ rhs_p[:, :, None])[:, :, 0]


@dataclass(frozen=True)
class Cofactors:
    """Cofactors (sigma0 = 1) from the reduced system. photo: (kP, kP) Q of the photo elements; point: (N, 3, 3)
    each point's block; point_photo: (M, 3, k) cov(point i_a, photo j_a) per observation a; point_gain: what two
    points' cross covariance takes (adjustment/joint_covariance.py)."""

    photo: np.ndarray
    point: np.ndarray
    point_photo: np.ndarray
    point_gain: np.ndarray  # (M, 3, k) Y_a^T = V_i^-1 W_a^T: point i_a's error is -sum_a Y_a^T dc_j(a) + its own


def cofactors(st: Structure, blocks: NormalBlocks) -> Cofactors:
    """Q_photo = S^-1 from the Cholesky factor, then every point's 3 x 3 block and the photo-point blocks by
    back-substitution over the pairs of observations: O(sum of squared track lengths), no full inverse."""
    n, k = st.n_photos, blocks.u.shape[1]
    v_inv = inverse_point_blocks(blocks.v)
    s, _, yt = reduced_system(st, blocks, v_inv)
    (c, lower), d = factor(s)
    inv_scaled, info = scipy.linalg.lapack.dpotri(c, lower=lower)
    if info != 0:
        raise AdjustmentError(f"bundle: expected the reduced system's inverse, found LAPACK dpotri info {info}")
    inv_scaled = np.tril(inv_scaled) + np.tril(inv_scaled, -1).T
    q = inv_scaled * d[:, None] * d[None, :]
    q4 = q.reshape(n, k, n, k).transpose(0, 2, 1, 3)  # q4[j, l] = Q_{jl} (k, k)
    jj = st.single.photos[:, 0]
    parts = [_group_apply(st.single, q4[jj, jj], yt, transpose=False)]
    if len(st.pairs.photos):
        ja, jb = st.pairs.photos.T
        parts += [_group_apply(st.pairs, q4[ja, jb], yt, transpose=t) for t in (False, True)]
    ht = np.zeros_like(yt)  # H_a^T
    _scatter_add(ht, np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))
    point = v_inv + np.add.reduceat(yt @ ht.transpose(0, 2, 1), st.point_starts, axis=0)
    return Cofactors(photo=q, point=point, point_photo=-ht, point_gain=yt)
