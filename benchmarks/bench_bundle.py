"""Bundle adjustment against pycolmap's on the same synthetic bundle (issue 15's benchmark), and the solver
measurement behind pipeline/adjustment/bundle.py's choice.

    python benchmarks/bench_bundle.py                         # 100 photos x 10,000 points x 8 observations
    python benchmarks/bench_bundle.py --photos 30 --points 2000
    python benchmarks/bench_bundle.py --solvers               # ours vs scipy.optimize.least_squares, mid-size

The bundle: photos on a sphere of radius 10 m (elevations -20..40 deg) looking at a cloud of points within 2 m
of its centre, each point on 8 photos drawn at random among those that image it; a 24 MP full-frame camera with
a 35 mm pinhole lens (pycolmap's PINHOLE model, the same fx = fy, cx, cy); N(0, 0.3 px) noise on every
observation; start values perturbed by 0.2 deg, 5 cm (photos) and 2 cm (points); 10 control points held fixed in
both (pycolmap: constant points), no other datum, the intrinsics constant, squared (trivial) loss, unit weights.
pycolmap needs the optional `bench` extra (pip install -e .[bench]).
"""

from __future__ import annotations

import argparse
import resource
import time
import tracemalloc

import numpy as np

from pipeline.adjustment.bundle import Control, adjust_bundle, film_observations
from pipeline.adjustment.collinearity import rotation_matrices
from pipeline.camera.frames import CV_FROM_CAM, WORLD_FROM_OBJECT, rotation_deg_from
from pipeline.camera.model import CameraModel

CAMERA = CameraModel(principal_distance_mm=35.0, pixel_pitch_mm=0.006, width_px=6000, height_px=4000, name="FF35")
SIGMA_PX = 0.3
N_CONTROL = 10


def _look_at(position_m: np.ndarray, target_m: np.ndarray, roll_rad: float) -> np.ndarray:
    """(3, 3) cam_from_object of a camera at position_m looking at target_m, rolled about its axis."""
    back = (position_m - target_m) / np.linalg.norm(position_m - target_m)  # y_c: from the scene to the camera
    right = np.cross(back, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    r = np.stack([right, back, np.cross(right, back)])  # rows x_c, y_c, z_c; normal case: identity
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]]) @ r


def synthetic_bundle(n_photos: int, n_points: int, per_point: int, seed: int = 15) -> dict:
    """Truth, noisy observations and perturbed start values of the module docstring's bundle."""
    rng = np.random.default_rng(seed)
    golden = np.pi * (3.0 - np.sqrt(5.0))
    elev = np.radians(-20.0 + 60.0 * (np.arange(n_photos) + 0.5) / n_photos)
    azim = golden * np.arange(n_photos)
    pos = 10.0 * np.column_stack([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    rot = np.stack([_look_at(p, rng.normal(0, 0.1, 3), rng.uniform(-np.pi, np.pi)) for p in pos])
    pts = rng.normal(0.0, 1.0, (n_points, 3))
    pts *= (2.0 * rng.uniform(0, 1, n_points) ** (1 / 3) / np.linalg.norm(pts, axis=1))[:, None]  # in a 2 m ball
    film = np.empty((n_photos, n_points, 2))
    visible = np.empty((n_photos, n_points), dtype=bool)
    half = np.array(CAMERA.format_mm) / 2 - 0.5
    for j in range(n_photos):
        film[j], depth = CAMERA.film_from_camera((pts - pos[j]) @ rot[j].T)
        visible[j] = (depth > 0) & np.all(np.abs(film[j]) < half, axis=1)
    keys = np.where(visible, rng.uniform(size=visible.shape), -1.0)
    chosen = np.argsort(-keys, axis=0)[:per_point]  # per point the per_point photos with the largest keys
    if not np.all(np.take_along_axis(visible, chosen, 0)):
        raise SystemExit("a point is visible on fewer photos than --per-point asks; use a smaller --per-point")
    photo = chosen.T.ravel()
    point = np.repeat(np.arange(n_points), per_point)
    sigma_mm = SIGMA_PX * CAMERA.pixel_pitch_mm
    observed = film[photo, point] + rng.normal(0.0, sigma_mm, (len(photo), 2))
    rot_deg = np.array([rotation_deg_from(r) for r in rot])
    return {
        "rot_deg": rot_deg,
        "pos": pos,
        "pts": pts,
        "photo": photo,
        "point": point,
        "film_mm": observed,
        "sigma_mm": sigma_mm,
        "control": np.arange(N_CONTROL),
        "start_rot_deg": rot_deg + rng.normal(0.0, 0.2, rot_deg.shape),
        "start_pos": pos + rng.normal(0.0, 0.05, pos.shape),
        "start_pts": pts + rng.normal(0.0, 0.02, pts.shape),
    }


def ours(b: dict, covariance: bool = True):
    obs = film_observations(b["photo"], b["point"], b["film_mm"], sigma_mm=b["sigma_mm"])
    ctrl = Control.of(b["control"], b["pts"][b["control"]], 0.0)
    start_pts = b["start_pts"].copy()
    return adjust_bundle(CAMERA, b["start_rot_deg"], b["start_pos"], start_pts, obs, ctrl, covariance=covariance)


def pycolmap_bundle(b: dict, tight: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, str]:
    """(cam_from_object (P, 3, 3), position_m (P, 3), points_m (N, 3), solve seconds, Ceres report) of pycolmap's
    bundle adjustment on the same observations, start values and constant control points; `tight`: Ceres's
    tolerances at 1e-15 (converged to rounding like ours), else pycolmap's defaults."""
    import pycolmap

    k = CAMERA.k_matrix
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(
        pycolmap.Camera(
            model="PINHOLE",
            width=CAMERA.width_px,
            height=CAMERA.height_px,
            params=[k[0, 0], k[1, 1], k[0, 2], k[1, 2]],
            camera_id=1,
        )
    )
    uv = CAMERA.pixel_from_film(b["film_mm"])  # pinhole: film = pixels affinely, the same objective up to pitch^2
    n_photos, n_points = len(b["pos"]), len(b["pts"])
    start_rot = rotation_matrices(np.radians(b["start_rot_deg"]))
    row_in_image = np.empty(len(uv), dtype=np.int64)
    for j in range(n_photos):
        on = np.flatnonzero(b["photo"] == j)
        row_in_image[on] = np.arange(len(on))
        cv_from_world = CV_FROM_CAM @ start_rot[j] @ WORLD_FROM_OBJECT
        t = -cv_from_world @ (WORLD_FROM_OBJECT @ b["start_pos"][j])
        image = pycolmap.Image(name=f"photo{j}", keypoints=uv[on], camera_id=1, image_id=j + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(cv_from_world), t))
    start = b["start_pts"].copy()
    start[b["control"]] = b["pts"][b["control"]]
    ids = np.empty(n_points, dtype=np.int64)
    order = np.argsort(b["point"], kind="stable")
    for i, obs in enumerate(np.split(order, np.cumsum(np.bincount(b["point"], minlength=n_points))[:-1])):
        track = pycolmap.Track()
        for o in obs:
            track.add_element(int(b["photo"][o]) + 1, int(row_in_image[o]))
        ids[i] = rec.add_point3D(WORLD_FROM_OBJECT @ start[i], track)
    options = pycolmap.BundleAdjustmentOptions(
        refine_focal_length=False, refine_principal_point=False, refine_extra_params=False, print_summary=False
    )
    options.ceres.loss_function_type = pycolmap.LossFunctionType.TRIVIAL
    solver = options.ceres.solver_options
    if tight:  # pycolmap's defaults stop on a gradient of 1e-4 (function and parameter tolerances off)
        solver.function_tolerance, solver.gradient_tolerance, solver.parameter_tolerance = 1e-15, 1e-15, 1e-15
    solver.max_num_iterations = 100
    config = pycolmap.BundleAdjustmentConfig()
    for j in range(n_photos):
        config.add_image(j + 1)
    for i in b["control"]:
        config.add_constant_point(int(ids[i]))
    t0 = time.perf_counter()
    adjuster = pycolmap.create_default_bundle_adjuster(options, config, rec)
    summary = adjuster.solve()
    seconds = time.perf_counter() - t0
    rot = np.empty((n_photos, 3, 3))
    pos = np.empty((n_photos, 3))
    for j in range(n_photos):
        pose = rec.images[j + 1].cam_from_world()
        cv_from_world = pose.rotation.matrix()
        rot[j] = CV_FROM_CAM @ cv_from_world @ WORLD_FROM_OBJECT
        pos[j] = -WORLD_FROM_OBJECT @ (cv_from_world.T @ pose.translation)
    pts = np.stack([WORLD_FROM_OBJECT @ rec.points3D[int(i)].xyz for i in ids])
    c = summary.ceres_summary
    report = (
        f"{c.linear_solver_type_used.name}, {c.num_successful_steps} + {c.num_unsuccessful_steps} rejected steps, "
        f"{c.num_threads_used} threads, {c.termination_type.name}, final cost {c.final_cost:.6e}"
    )
    return rot, pos, pts, seconds, report


def _times(seconds) -> str:
    return "[" + ", ".join(f"{t:.2f}" for t in seconds) + "] s"


def _peak_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2  # kB on Linux


def compare(args) -> None:
    t0 = time.perf_counter()
    b = synthetic_bundle(args.photos, args.points, args.per_point)
    print(
        f"bundle: {args.photos} photos x {args.points} points x {args.per_point} observations per point = "
        f"{len(b['photo'])} observations ({time.perf_counter() - t0:.1f} s to build); peak memory so far "
        f"{_peak_gb():.2f} GB"
    )
    mine = ours(b)
    peak_ours = _peak_gb()
    tracemalloc.start()  # a separate run: tracing slows allocations, so it is not one of the timed ones
    ours(b)
    traced_gb = tracemalloc.get_traced_memory()[1] / 1024**3
    tracemalloc.stop()
    peers = ("Ceres tolerances 1e-15", "pycolmap's default tolerances")
    if not args.no_pycolmap:
        try:
            import pycolmap
        except ImportError as exc:
            raise SystemExit(
                f"pycolmap is not installed ({exc}); install the bench extra: pip install -e .[bench]"
            ) from exc
    # interleaved, best of --repeat each: this machine's speed drifts by tens of percent from run to run
    results, runs = [], {label: [] for label in peers}
    for _ in range(args.repeat):
        results.append(ours(b))
        if not args.no_pycolmap:
            for tight, label in zip((True, False), peers):
                runs[label].append(pycolmap_bundle(b, tight))
    t_ours = min(r.timings_s["iterations"] for r in results)
    t_cov = min(r.timings_s["covariance"] for r in results)
    var = np.einsum("nii->ni", mine.point_cov_prior_m2)
    free_pts = np.setdiff1d(np.arange(args.points), b["control"])
    n_cov = int(np.sum(np.all(np.isfinite(var[free_pts]) & (var[free_pts] > 0), axis=1)))
    sig = np.sqrt(np.einsum("nii->ni", mine.point_cov_m2))
    print(
        f"ours:     {t_ours:.2f} s (best of {_times(r.timings_s['iterations'] for r in results)}) for "
        f"{mine.iterations} iterations (Schur complement, dense Cholesky of the "
        f"{6 * args.photos} x {6 * args.photos} reduced system); sigma0^2 = {mine.sigma0_sq:.4f} "
        f"(redundancy {mine.redundancy})"
    )
    print(
        f"          covariance diagonal (3 x 3 block) of every point: {n_cov} of the {len(free_pts)} free points "
        f"positive (the {N_CONTROL} fixed control points: 0), in {t_cov:.2f} s; median sigma "
        f"{1e3 * np.median(sig[free_pts]):.3f} mm; peak memory {peak_ours:.2f} GB (process), {traced_gb:.2f} GB "
        "allocated by the adjustment (tracemalloc)"
    )
    if args.no_pycolmap:
        return
    size_m = float(np.sqrt(np.mean(np.sum((b["pos"] - b["pts"].mean(0)) ** 2, axis=1))))
    timed = {}
    for label in peers:
        rot, pos, pts, _, report = runs[label][0]
        t_colmap = min(r[3] for r in runs[label])
        d_pts, d_pos = np.abs(pts - mine.points_m).max(), np.abs(pos - mine.position_m).max()
        d_rot = np.abs(rot - mine.cam_from_object).max()
        rel = max(d_pts, d_pos) / size_m
        timed[label] = (t_colmap, rel)
        print(
            f"pycolmap, {label}: {t_colmap:.2f} s (best of {_times(r[3] for r in runs[label])}; pycolmap "
            f"{pycolmap.__version__}, Ceres); {report}"
        )
        print(
            f"          against ours: max |dX| points {d_pts:.2e} m, projection centres {d_pos:.2e} m, rotation "
            f"matrix elements {d_rot:.2e}; relative to the network's size ({size_m:.1f} m): {rel:.2e} (target "
            f"<= 1e-6); max |dX| / sigma_X {(np.abs(pts - mine.points_m)[free_pts] / sig[free_pts]).max():.2e}"
        )
    # the peer's time: its fastest run that reaches the same solution (within the target)
    label, (t_colmap, _) = min(
        ((k, v) for k, v in timed.items() if v[1] <= 1e-6), key=lambda kv: kv[1][0], default=(peers[0], timed[peers[0]])
    )
    print(
        f"time: ours / pycolmap ({label}) = {t_ours / t_colmap:.2f} (target <= 1.5; ours {t_ours:.2f} s, target "
        f"<= 60 s); with our covariances {(t_ours + t_cov) / t_colmap:.2f}; peak memory {_peak_gb():.2f} GB with "
        "both (target <= 4 GB)"
    )


def solvers(args) -> None:
    """Ours (Schur complement + Gauss-Newton/LM) against scipy.optimize.least_squares on the same mid-size bundle:
    trust-region reflective with the analytic sparse Jacobian (LSMR), and with jac_sparsity (finite differences
    over a column grouping)."""
    import scipy.optimize
    import scipy.sparse

    from pipeline.adjustment.collinearity import project_with_jacobians, rotation_increment
    from pipeline.camera.frames import cross_matrix

    b = synthetic_bundle(args.photos, args.points, args.per_point)
    t0 = time.perf_counter()
    mine = ours(b, covariance=False)
    print(
        f"ours (Schur + GN/LM): {time.perf_counter() - t0:.2f} s, {mine.iterations} iterations, "
        f"sigma0^2 {mine.sigma0_sq:.6f}"
    )
    n_photos, n_points = len(b["pos"]), len(b["pts"])
    free = np.setdiff1d(np.arange(n_points), b["control"])
    cams = [CAMERA] * n_photos
    rot0 = rotation_matrices(np.radians(b["start_rot_deg"]))
    m = len(b["photo"])
    pts_fixed = b["pts"].copy()

    def unpack(x):
        rot = rot0 @ rotation_increment(x[: 3 * n_photos].reshape(-1, 3))  # rotations about the start's attitude
        pos = x[3 * n_photos : 6 * n_photos].reshape(-1, 3)
        pts = pts_fixed.copy()
        pts[free] = x[6 * n_photos :].reshape(-1, 3)
        return rot, pos, pts

    def fun(x):
        rot, pos, pts = unpack(x)
        film = project_with_jacobians(cams, rot, pos, pts, b["photo"], b["point"], jacobians=False)[0]
        return ((b["film_mm"] - film) / b["sigma_mm"]).ravel()

    col_of_point = np.full(n_points, -1)
    col_of_point[free] = np.arange(len(free))
    rows = np.repeat(np.arange(2 * m), 9).reshape(m, 2, 9)
    cols = np.empty((m, 2, 9), dtype=np.int64)
    cols[:, :, :3] = 3 * b["photo"][:, None, None] + np.arange(3)
    cols[:, :, 3:6] = 3 * n_photos + 3 * b["photo"][:, None, None] + np.arange(3)
    cols[:, :, 6:] = 6 * n_photos + 3 * col_of_point[b["point"]][:, None, None] + np.arange(3)
    keep = np.ones((m, 2, 9), dtype=bool)
    keep[:, :, 6:] = (col_of_point[b["point"]] >= 0)[:, None, None]  # control points are constants
    n_x = 6 * n_photos + 3 * len(free)

    def jac(x):
        rot, pos, pts = unpack(x)
        _, _, je, jp = project_with_jacobians(cams, rot, pos, pts, b["photo"], b["point"])
        # d/d delta of R0 exp([delta]x) is the increment about the current attitude times SO(3)'s right Jacobian
        delta = x[: 3 * n_photos].reshape(-1, 3)
        theta = np.maximum(np.linalg.norm(delta, axis=1), 1e-12)[:, None, None]
        k = cross_matrix(delta)
        right = np.eye(3) - (1 - np.cos(theta)) / theta**2 * k + (theta - np.sin(theta)) / theta**3 * (k @ k)
        je[:, :, :3] = je[:, :, :3] @ right[b["photo"]]
        vals = -np.concatenate([je, jp], axis=2) / b["sigma_mm"]
        return scipy.sparse.csr_matrix((vals[keep], (rows[keep], cols[keep])), shape=(2 * m, n_x))

    x0 = np.concatenate([np.zeros(3 * n_photos), b["start_pos"].ravel(), b["start_pts"][free].ravel()])
    pattern = scipy.sparse.csr_matrix((np.ones(keep.sum()), (rows[keep], cols[keep])), shape=(2 * m, n_x))
    # LSMR solves each trust-region subproblem only approximately; its default tolerances (1e-8 relative) stall
    # the outer iteration above the rounding level, hence the tighter ones
    lsmr = {"atol": 1e-14, "btol": 1e-14, "maxiter": 10 * n_x}
    for name, kw in (
        ("least_squares trf, analytic sparse Jacobian, lsmr", {"jac": jac}),
        ("least_squares trf, jac_sparsity (finite differences), lsmr", {"jac_sparsity": pattern}),
    ):
        t0 = time.perf_counter()
        sol = scipy.optimize.least_squares(
            fun,
            x0,
            method="trf",
            tr_solver="lsmr",
            tr_options=lsmr,
            x_scale="jac",
            ftol=args.ftol,
            xtol=args.ftol,
            gtol=args.ftol,
            max_nfev=args.max_nfev,
            **kw,
        )
        _, pos, pts = unpack(sol.x)
        dx = max(np.abs(pts - mine.points_m).max(), np.abs(pos - mine.position_m).max())
        print(
            f"{name}: {time.perf_counter() - t0:.2f} s, {sol.nfev} evaluations ({sol.status}: {sol.message}); "
            f"sigma0^2 {2 * sol.cost / mine.redundancy:.6f}; max |dX| to ours {dx:.2e} m"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--photos", type=int, default=None)
    parser.add_argument("--points", type=int, default=None)
    parser.add_argument("--per-point", type=int, default=8)
    parser.add_argument("--solvers", action="store_true", help="ours vs scipy.optimize.least_squares (mid-size)")
    parser.add_argument("--max-nfev", type=int, default=200, help="least_squares' evaluation limit (--solvers)")
    parser.add_argument("--ftol", type=float, default=1e-12, help="least_squares' ftol = xtol = gtol (--solvers)")
    parser.add_argument("--no-pycolmap", action="store_true", help="ours alone")
    parser.add_argument("--repeat", type=int, default=3, help="runs of each solver; the best time is compared")
    args = parser.parse_args()
    if args.solvers:
        args.photos, args.points = args.photos or 30, args.points or 2000
        solvers(args)
    else:
        args.photos, args.points = args.photos or 100, args.points or 10_000
        compare(args)


if __name__ == "__main__":
    main()
