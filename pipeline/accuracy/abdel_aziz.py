"""Accuracy models of the normal case of close-range photogrammetry (Abdel-Aziz 1982) and a rigorous one.

Pure numpy functions, no I/O. Units are in the names: object quantities in metres (`_m`), film quantities and
the image standard deviation in millimetres (`_mm`). Since sigma_X [m] = D [m] / c [mm] * sigma [mm], every
sigma returned here is in metres. Results are (3,) arrays ordered (X, Y, Z) in the paper's frame: X along the
base, Y the depth axis, Z up.

Equation numbers refer to the paper (shared/seeds/000_*.txt). Two printing errors are corrected here:
equation 16 lacks its trailing sigma, and equation 18 prints (Y_i / B)^2 where equations 8 and 14 and a
dimensional check give (Y_i / c)^2.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

SQRT2 = float(np.sqrt(2.0))


# --- present formulas -------------------------------------------------------------------------------------


def present_sigma_m(mean_distance_m: float, c_mm: float, base_m: float, sigma_mm: float) -> np.ndarray:
    """Equations 1-3, the aerial-style formulas: (3,) sigma (X, Y, Z) in m.

    The paper prints them with aerial axis names (depth = Z). In its close-range frame the depth is Y, so
    D^2 / (c B) * sqrt(2) * sigma is the Y error; Table 1's Pre columns confirm this reading.
    """
    planimetric = mean_distance_m / c_mm * sigma_mm
    depth = mean_distance_m**2 / (c_mm * base_m) * SQRT2 * sigma_mm
    return np.array([planimetric, depth, planimetric])


# --- the normal-case intersection ----------------------------------------------------------------------------


def normal_case_intersection_m(
    x1_mm: np.ndarray, z1_mm: np.ndarray, x2_mm: np.ndarray, z2_mm: np.ndarray, base_m: float, c_mm: float
) -> np.ndarray:
    """Equations 4-6: (3, N) object coordinates relative to station 1 as (X - X01, Y0 - Y, Z - Z0) in m.

    The paper writes Y relative to the station, which is negative; here the second row is the (positive)
    object distance. Equation 5 as printed reads Y_i / 2; the c of equation 4 belongs there too.
    """
    distance = base_m * c_mm / (x1_mm - x2_mm)
    return np.stack([distance * x1_mm / c_mm, distance, distance * (z1_mm + z2_mm) / (2 * c_mm)])


# --- per-point formulas -------------------------------------------------------------------------------------


def per_point_sigma_m(
    x_rel_m: np.ndarray, distance_m: np.ndarray, z_rel_m: np.ndarray, c_mm: float, base_m: float, sigma_mm: float
) -> np.ndarray:
    """Equations 7-9: (N, 3) sigma (X, Y, Z) in m of each point.

    x_rel_m, z_rel_m: (N,) point X and Z relative to station 1; distance_m: (N,) object distance (Y0 - Y).
    These are the exact first-order propagation of N(0, sigma) image errors through equations 4-6.
    """
    scale = distance_m / c_mm * sigma_mm
    u = x_rel_m / base_m
    w = z_rel_m / base_m
    sx = scale * np.sqrt(2 * u**2 - 2 * u + 1)
    sy = distance_m**2 / (c_mm * base_m) * SQRT2 * sigma_mm
    sz = scale * np.sqrt(0.5 + 2 * w**2)
    return np.column_stack([sx, np.broadcast_to(sy, sx.shape), sz])


# --- proposed formulas ---------------------------------------------------------------------------------------


def mean_s2(h1: float, h2: float) -> float:
    """Equation 10.3: mean of S^2 = 2 u^2 - 2 u + 1 over -h1 <= u = X/B <= h2.

    With signed h1 this one expression covers 10.1 (h1 < 0) and 10.2 as well.
    """
    return 2.0 / 3.0 * (h1**2 + h2**2 - h1 * h2) + (h1 - h2) + 1.0


def mean_r2(v1: float, v2: float) -> float:
    """Equation 13: mean of R^2 = 0.5 + 2 w^2 over -v1 <= w = Z/B <= v2."""
    return 0.5 + 2.0 / 3.0 * (v1**2 + v2**2 - v1 * v2)


def plane_sigma_m(
    distance_m: float, h1: float, h2: float, v1: float, v2: float, c_mm: float, base_m: float, sigma_mm: float
) -> np.ndarray:
    """Equations 12, 15, 14: (3,) average sigma (X, Y, Z) in m over a plane at `distance_m` whose stereo
    coverage, in units of the base and relative to station 1, spans -h1..h2 along X and -v1..v2 along Z."""
    scale = distance_m / c_mm * sigma_mm
    return np.array(
        [
            scale * np.sqrt(mean_s2(h1, h2)),
            distance_m**2 / (c_mm * base_m) * SQRT2 * sigma_mm,
            scale * np.sqrt(mean_r2(v1, v2)),
        ]
    )


@dataclass(frozen=True)
class Coverage:
    """Stereo coverage of a plane in m relative to station 1 (the paper's H1B, H2B, V1B, V2B, signed: H1B < 0
    when the coverage starts left of station 1)."""

    h1b_m: float
    h2b_m: float
    v1b_m: float
    v2b_m: float


@dataclass(frozen=True)
class ProposedResult:
    sigma_m: np.ndarray  # (3,)
    centre_distance_m: float  # Yc
    h1: float
    h2: float
    v1: float
    v2: float


def centre_of_gravity_distance_m(distances_m: np.ndarray, counts: np.ndarray) -> float:
    """Yc = sum(n_i D_i) / sum(n_i): distance of the centre-of-gravity plane."""
    counts = np.asarray(counts, dtype=float)
    return float(np.dot(counts, distances_m) / counts.sum())


def proposed_sigma_m(
    coverage_far: Coverage,
    far_distance_m: float,
    distances_m: np.ndarray,
    counts: np.ndarray,
    c_mm: float,
    base_m: float,
    sigma_mm: float,
) -> ProposedResult:
    """The paper's "mathematical calculations": equations 12, 14, 15 on the centre-of-gravity plane.

    coverage_far: stereo coverage on the farthest plane (distance Ym = far_distance_m); distances_m, counts:
    (P,) distance and visible count of each plane. The coverage is scaled by Yc / Ym about the stations and
    divided by B.
    """
    yc = centre_of_gravity_distance_m(distances_m, counts)
    k = yc / far_distance_m / base_m
    h1, h2 = -coverage_far.h1b_m * k, coverage_far.h2b_m * k
    v1, v2 = -coverage_far.v1b_m * k, coverage_far.v2b_m * k
    sigma = plane_sigma_m(yc, h1, h2, v1, v2, c_mm, base_m, sigma_mm)
    return ProposedResult(sigma_m=sigma, centre_distance_m=yc, h1=h1, h2=h2, v1=v1, v2=v2)


# --- numerical integration -----------------------------------------------------------------------------------


def integration_sigma_m(per_point_sigma: np.ndarray) -> np.ndarray:
    """Equations 16-18: (3,) RMS over points of the per-point sigmas (N, 3) of equations 7-9."""
    return np.sqrt(np.mean(per_point_sigma**2, axis=0))


# --- Monte Carlo simulation ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class SimulationResult:
    """rms_m: (3,) RMS over all points and trials of computed - true (X, Y, Z); se_m: (3,) its Monte Carlo
    standard error; trial_rms_m: (T, 3) the RMS over the points within each trial, i.e. what a study with a
    single noise draw per point would have reported; n_nonpositive_parallax: how many of the T N simulated
    parallaxes x1 - x2 came out <= 0 (the intersection at infinity or behind the stations). When any did, the noise
    reaches the parallax: equations 4-6 then have no finite mean square (1/p of a normal p has none), and the RMS
    is not an accuracy (predict_case leaves the simulation out)."""

    rms_m: np.ndarray
    se_m: np.ndarray
    trial_rms_m: np.ndarray
    n_nonpositive_parallax: int = 0


# Elements per chunk: small enough to stay in cache-friendly memory, large enough to amortise Python overhead.
_CHUNK_ELEMENTS = 1 << 18


def _simulate_chunk(
    seed: np.random.SeedSequence,
    n_trials: int,
    x1_mm: np.ndarray,
    x2_mm: np.ndarray,
    zsum_mm: np.ndarray,
    true_rel_m: np.ndarray,
    base_m: float,
    c_mm: float,
    sigma_mm: float,
) -> tuple[np.ndarray, int]:
    """(n_trials, 3) sum over points of squared errors (X, Y, Z) for a block of trials, and how many of its noisy
    parallaxes were <= 0.

    float32 with float64 sums: the rounding of a coordinate (~1e-7 relative) is four orders of magnitude
    below the errors simulated, and halving the memory traffic is what keeps 10,000 trials fast. The buffers
    are reused in place; the comments give what each holds.
    """
    rng = np.random.Generator(np.random.SFC64(seed))
    f32 = np.float32
    e1, e2, ez = rng.standard_normal((3, n_trials, len(x1_mm)), dtype=f32)
    e1 *= f32(sigma_mm)
    e1 += x1_mm  # e1: noisy x1
    e2 *= f32(-sigma_mm)
    e2 += e1
    e2 -= x2_mm  # e2: noisy parallax p = x1 - x2
    nonpositive = int(np.count_nonzero(e2 <= 0)) if e2.min() <= 0 else 0  # min: one pass; count: only when some
    np.reciprocal(e2, out=e2)  # e2: 1 / p
    out = np.empty((n_trials, 3))
    e1 *= e2
    e1 *= f32(base_m)  # e1: X - X01 = B x1 / p  (equations 4 and 6)
    e1 -= true_rel_m[0]
    out[:, 0] = np.einsum("ij,ij->i", e1, e1, dtype=np.float64)
    ez *= f32(sigma_mm * SQRT2)  # z1 + z2 carries the sum of two N(0, sigma) errors
    ez += zsum_mm
    ez *= e2
    ez *= f32(base_m / 2)  # ez: Z - Z0 = B (z1 + z2) / (2 p)  (equations 5 and 6)
    ez -= true_rel_m[2]
    out[:, 2] = np.einsum("ij,ij->i", ez, ez, dtype=np.float64)
    e2 *= f32(base_m * c_mm)  # e2: Y0 - Y = B c / p  (equation 6)
    e2 -= true_rel_m[1]
    out[:, 1] = np.einsum("ij,ij->i", e2, e2, dtype=np.float64)
    return out, nonpositive


def simulate_normal_case(
    film1_mm: np.ndarray,
    film2_mm: np.ndarray,
    true_rel_m: np.ndarray,
    base_m: float,
    c_mm: float,
    sigma_mm: float,
    trials: int,
    seed: np.random.SeedSequence,
    workers: int | None = None,
) -> SimulationResult:
    """The paper's simulation: N(0, sigma) on x1, z1, x2, z2, intersection by equations 4-6, RMS of the
    differences from the true coordinates.

    film1_mm, film2_mm: (N, 2) true film (x, z) on each photo; true_rel_m: (3, N) true (X - X01, Y0 - Y,
    Z - Z0). Vectorised over trials in blocks run on `workers` threads. Every block draws from its own child
    of `seed`, and the blocks depend only on N and `trials`, so the result is the same for any worker count.

    z1 and z2 enter equation 5 only through their sum, so one N(0, sqrt(2) sigma) draw stands for the two:
    the same distribution of every output, a quarter fewer random numbers.
    """
    n = len(film1_mm)
    f32 = np.float32
    x1, x2 = film1_mm[:, 0].astype(f32), film2_mm[:, 0].astype(f32)
    zsum = (film1_mm[:, 1] + film2_mm[:, 1]).astype(f32)
    true_rel_m = np.asarray(true_rel_m, dtype=f32)
    block = max(1, _CHUNK_ELEMENTS // n)
    sizes = [min(block, trials - s) for s in range(0, trials, block)]
    seeds = seed.spawn(len(sizes))
    workers = workers or min(2, os.cpu_count() or 1)

    def run(i: int) -> tuple[np.ndarray, int]:
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # a parallax <= 0 is counted instead
            return _simulate_chunk(seeds[i], sizes[i], x1, x2, zsum, true_rel_m, base_m, c_mm, sigma_mm)

    if workers == 1:
        parts = [run(i) for i in range(len(sizes))]
    else:
        with ThreadPoolExecutor(workers) as pool:
            parts = list(pool.map(run, range(len(sizes))))
    sq = np.concatenate([p for p, _ in parts]) / n  # (T, 3) mean squared error within each trial
    with np.errstate(invalid="ignore", over="ignore"):  # inf where a parallax was <= 0: counted, not warned
        mse = sq.mean(axis=0)
        rms = np.sqrt(mse)
        # delta method: se(sqrt(m)) = se(m) / (2 sqrt(m))
        se = sq.std(axis=0, ddof=1) / np.sqrt(trials) / (2 * rms)
    return SimulationResult(rms_m=rms, se_m=se, trial_rms_m=np.sqrt(sq),
                            n_nonpositive_parallax=sum(k for _, k in parts))  # fmt: skip
