#!/usr/bin/python3
"""Peer camera calibration with mrcal, on detections given as JSON; for comparison with our own calibration.

    /usr/bin/python3 benchmarks/peers/mrcal_calibrate.py IN.json OUT.json

Runs under the SYSTEM Python (/usr/bin/python3) with Debian's python3-mrcal 2.2 and Debian's numpy (1.24): PyPI has
mrcal wheels only for cp312+, and the project venv's numpy 2.x must not be mixed with Debian's. Install it with
`bash scripts/setup_peers.sh`. The script imports nothing from the repository, so it can run isolated (`python3 -I`).

Units: pixels for image coordinates, intrinsics and uncertainties (pixel centres at integer coordinates, (0, 0) the
centre of the top-left pixel, as in OpenCV); the board's length unit (that of `board.spacing`) for distances.

IN.json (fields marked * are optional):
    image_width, image_height    imager size [px]
    lensmodel                    LENSMODEL_OPENCV4 / 5 / 8 / 12: mrcal's OpenCV models; the distortion coefficients
                                 are in OpenCV's order (OPENCV5: k1 k2 p1 p2 k3; OPENCV8: ... k4 k5 k6)
    board                        {width, height, spacing}: a planar grid of width x height points, `spacing` apart
    views                        [{name, ids, uv_px}]: per image, the ids of the detected grid points (row-major,
                                 id = j * width + i for the point (i * spacing, j * spacing, 0)) and their pixels
    *observed_pixel_uncertainty_px  1-sigma noise of one detected coordinate [px] for the uncertainty propagation;
                                 default: estimated from the solve's residuals (std of the inlier residuals, as mrcal)
    *intrinsics_start            {fx, fy, cx, cy, dist}: seed in `lensmodel` (dist may be shorter: zero-padded);
                                 default: mrcal's seeding (seed_stereographic), as mrcal-calibrate-cameras does
    *focal_estimate_px           focal length [px] for mrcal's seeding; default: the best of 0.5, 1 and 2 x width
    *uncertainty_at              {uv_px: [[u, v], ...], distance}: where to evaluate the projection uncertainty;
                                 distance along the ray in board units, null = at infinity; default: image centre
                                 and the four corners at the median camera-to-board distance
    *outlier_rejection           mrcal's outlier rejection in the final solve (default true, as mrcal's CLI)
    *regularization              mrcal's light regularization in the final solve (default true, as mrcal's CLI)
    *solve_calobject_warp        also solve mrcal's board-flex parameters (default false: a flat board, as OpenCV)

OUT.json: mrcal_version, lensmodel, fx, fy, cx, cy, dist [px; unitless], rms_reprojection_px (sqrt of the mean
squared reprojection error over inlier points, OpenCV's definition), n_outliers (points rejected by mrcal, not counting
undetected ones), observed_pixel_uncertainty_px (+ its source), intrinsics_sigma {fx, fy, cx, cy, dist} [px; unitless],
projection_uncertainty_px {uv_px, distance, worst, rms} [px; null where the model cannot unproject the pixel],
method_note, and bookkeeping (views used and dropped, point counts, seed, calobject_warp, timings [s]).

Exit status: 0 done; 2 bad input file (message on stderr); 3 mrcal not importable; 1 the solve failed.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

# Lens models accepted: mrcal's OpenCV family, whose parameters are (fx, fy, cx, cy) + OpenCV's distortion vector in
# OpenCV's order, so the result compares 1:1 with cv2.calibrateCamera. Value: the number of distortion coefficients.
LENSMODELS = {"LENSMODEL_OPENCV4": 4, "LENSMODEL_OPENCV5": 5, "LENSMODEL_OPENCV8": 8, "LENSMODEL_OPENCV12": 12}
# mrcal seeds each view's board pose with solvePnP, which needs a handful of points; sparser views are dropped.
MIN_POINTS_PER_VIEW = 6
# Focal-length seeds tried when neither intrinsics_start nor focal_estimate_px is given, as multiples of the width:
# mrcal's seeding needs a focal estimate (its CLI requires --focal), and these span ~28 to ~90 degrees of field.
FOCAL_SEED_FACTORS = (0.5, 1.0, 2.0)
# An RMS above this [px] means the detections do not fit the board at all (a sub-pixel detector gives ~0.1-1 px):
# the solve still "succeeds", so say so on stderr.
RMS_WARNING_PX = 5.0


class InputError(Exception):
    """A problem with IN.json: reported on stderr with exit status 2."""


def _number(value, what: str, *, positive: bool = False) -> float:
    """`value` as a finite float, else InputError naming `what`."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{what} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise InputError(f"{what} must be > 0, got {value!r}")
    return float(value)


def _integer(value, what: str, *, minimum: int) -> int:
    """`value` as an int >= minimum, else InputError naming `what`."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise InputError(f"{what} must be an integer >= {minimum}, got {value!r}")
    return value


def _uv_list(value, what: str) -> list[list[float]]:
    """`value` as a list of [u, v] pixel pairs, else InputError naming `what`."""
    if not isinstance(value, list):
        raise InputError(f"{what} must be a list of [u, v] pairs")
    out = []
    for k, uv in enumerate(value):
        if not isinstance(uv, (list, tuple)) or len(uv) != 2:
            raise InputError(f"{what}[{k}] must be a [u, v] pair, got {uv!r}")
        out.append([_number(uv[0], f"{what}[{k}][0]"), _number(uv[1], f"{what}[{k}][1]")])
    return out


def load_input(path: str) -> dict:
    """Read and validate IN.json; returns the normalised problem (plain Python types). Raises InputError."""
    try:
        with open(path, encoding="utf-8") as f:
            cfg = json.load(f)
    except OSError as e:
        raise InputError(f"cannot read {path}: {e.strerror}") from None
    except json.JSONDecodeError as e:
        raise InputError(f"{path} is not valid JSON: {e}") from None
    if not isinstance(cfg, dict):
        raise InputError(f"{path}: the top level must be a JSON object")
    for key in ("image_width", "image_height", "lensmodel", "board", "views"):
        if key not in cfg:
            raise InputError(f"{path}: missing required field '{key}'")

    p = {
        "image_width": _integer(cfg["image_width"], "image_width", minimum=1),
        "image_height": _integer(cfg["image_height"], "image_height", minimum=1),
    }
    if cfg["lensmodel"] not in LENSMODELS:
        raise InputError(f"lensmodel must be one of {sorted(LENSMODELS)}, got {cfg['lensmodel']!r}")
    p["lensmodel"] = cfg["lensmodel"]

    board = cfg["board"]
    if not isinstance(board, dict) or any(k not in board for k in ("width", "height", "spacing")):
        raise InputError("board must be an object with width, height (grid points) and spacing")
    p["board"] = {
        "width": _integer(board["width"], "board.width", minimum=2),
        "height": _integer(board["height"], "board.height", minimum=2),
        "spacing": _number(board["spacing"], "board.spacing", positive=True),
    }
    n_grid = p["board"]["width"] * p["board"]["height"]

    if not isinstance(cfg["views"], list) or not cfg["views"]:
        raise InputError("views must be a non-empty list")
    p["views"] = []
    for k, view in enumerate(cfg["views"]):
        where = f"views[{k}]"
        if not isinstance(view, dict) or "ids" not in view or "uv_px" not in view:
            raise InputError(f"{where} must be an object with ids and uv_px")
        name = str(view.get("name", f"view{k}"))
        ids = view["ids"]
        if not isinstance(ids, list):
            raise InputError(f"{where} ({name}): ids must be a list of integers")
        ids = [_integer(i, f"{where} ({name}).ids[{n}]", minimum=0) for n, i in enumerate(ids)]
        uv = _uv_list(view["uv_px"], f"{where} ({name}).uv_px")
        if len(ids) != len(uv):
            raise InputError(f"{where} ({name}): {len(ids)} ids but {len(uv)} uv_px points")
        if ids and max(ids) >= n_grid:
            raise InputError(f"{where} ({name}): id {max(ids)} is outside the {n_grid}-point board grid")
        if len(set(ids)) != len(ids):
            raise InputError(f"{where} ({name}): repeated ids")
        p["views"].append({"name": name, "ids": ids, "uv_px": uv})

    sigma = cfg.get("observed_pixel_uncertainty_px")
    p["observed_pixel_uncertainty_px"] = (
        None if sigma is None else _number(sigma, "observed_pixel_uncertainty_px", positive=True)
    )

    start = cfg.get("intrinsics_start")
    if start is not None:
        if not isinstance(start, dict) or any(k not in start for k in ("fx", "fy", "cx", "cy")):
            raise InputError("intrinsics_start must be an object with fx, fy, cx, cy and optionally dist")
        dist = start.get("dist", [])
        if not isinstance(dist, list) or len(dist) > LENSMODELS[p["lensmodel"]]:
            raise InputError(
                f"intrinsics_start.dist must be a list of at most {LENSMODELS[p['lensmodel']]} "
                f"coefficients for {p['lensmodel']}"
            )
        p["intrinsics_start"] = {
            **{
                k: _number(start[k], f"intrinsics_start.{k}", positive=k in ("fx", "fy"))
                for k in ("fx", "fy", "cx", "cy")
            },
            "dist": [_number(d, f"intrinsics_start.dist[{n}]") for n, d in enumerate(dist)],
        }
    else:
        p["intrinsics_start"] = None

    focal = cfg.get("focal_estimate_px")
    p["focal_estimate_px"] = None if focal is None else _number(focal, "focal_estimate_px", positive=True)

    at = cfg.get("uncertainty_at")
    if at is not None:
        if not isinstance(at, dict) or "uv_px" not in at:
            raise InputError("uncertainty_at must be an object with uv_px and distance")
        distance = at.get("distance")
        p["uncertainty_at"] = {
            "uv_px": _uv_list(at["uv_px"], "uncertainty_at.uv_px"),
            "distance": None if distance is None else _number(distance, "uncertainty_at.distance", positive=True),
        }
    else:
        p["uncertainty_at"] = None

    for key, default in (("outlier_rejection", True), ("regularization", True), ("solve_calobject_warp", False)):
        value = cfg.get(key, default)
        if not isinstance(value, bool):
            raise InputError(f"{key} must be true or false, got {value!r}")
        p[key] = value
    return p


def mrcal_version() -> str:
    """mrcal's version: the Debian package's (mrcal 2.2 has no __version__ and no Python package metadata)."""
    import mrcal

    version = getattr(mrcal, "__version__", None)
    if version:
        return str(version)
    try:
        out = subprocess.run(
            ["dpkg-query", "-W", "-f=${Version}", "python3-mrcal"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
        return f"{out.stdout.strip()} (Debian python3-mrcal)"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


class Calibration:
    """One monocular mrcal calibration: the observation array, the seed, the staged solves and the read-outs."""

    def __init__(self, problem: dict):
        import numpy as np

        self.np = np
        self.p = problem
        self.lensmodel = problem["lensmodel"]
        board = problem["board"]
        self.W, self.H, self.spacing = board["width"], board["height"], board["spacing"]
        self.imagersizes = np.array([[problem["image_width"], problem["image_height"]]], dtype=np.int32)

        # mrcal's board observations: (Nframes, H, W, 3) of (x, y, weight), grid point (i, j) at [.., j, i, :].
        # Undetected points get weight -1: mrcal's marker for outliers, which every stage (seeding included) skips.
        self.views, self.views_dropped, rows = [], [], []
        for view in problem["views"]:
            if len(view["ids"]) < MIN_POINTS_PER_VIEW:
                self.views_dropped.append(view["name"])
                continue
            obs = np.zeros((self.H, self.W, 3))
            obs[..., 2] = -1.0
            for pid, (u, v) in zip(view["ids"], view["uv_px"]):
                obs[pid // self.W, pid % self.W] = (u, v, 1.0)
            rows.append(obs)
            self.views.append(view["name"])
        if self.views_dropped:
            print(
                f"mrcal_calibrate: dropped {len(self.views_dropped)} view(s) with < {MIN_POINTS_PER_VIEW} points: "
                f"{', '.join(self.views_dropped)}",
                file=sys.stderr,
            )
        if len(rows) < 2:
            raise InputError(f"need at least 2 views with >= {MIN_POINTS_PER_VIEW} points, have {len(rows)}")
        self.observations = np.array(rows)
        self.missing = self.observations[..., 2] < 0
        n = len(rows)
        # One stationary camera (intrinsics 0, at the reference: extrinsics -1), one board pose per view.
        self.indices_frame_camera = np.array([[i, 0] for i in range(n)], dtype=np.int32)
        self.indices_fce = np.array([[i, 0, -1] for i in range(n)], dtype=np.int32)
        self.n_dist = LENSMODELS[self.lensmodel]

    def _inputs(self, lensmodel, intrinsics, frames, **flags) -> dict:
        """mrcal.optimize's keyword arguments for this problem; `flags` choose what is optimized."""
        np = self.np
        inputs = dict(
            intrinsics=intrinsics,
            extrinsics_rt_fromref=np.zeros((0, 6)),
            frames_rt_toref=frames,
            points=None,
            observations_board=self.observations,
            indices_frame_camintrinsics_camextrinsics=self.indices_fce,
            observations_point=None,
            indices_point_camintrinsics_camextrinsics=None,
            lensmodel=lensmodel,
            imagersizes=self.imagersizes,
            calobject_warp=None,
            calibration_object_spacing=self.spacing,
            # mrcal.projection_uncertainty refuses optimization_inputs without this flag, even with no extrinsics.
            do_optimize_extrinsics=True,
            do_optimize_frames=True,
            do_optimize_calobject_warp=False,
            do_optimize_intrinsics_core=True,
            do_optimize_intrinsics_distortions=True,
            do_apply_outlier_rejection=False,
            do_apply_regularization=False,
            verbose=False,
        )
        inputs.update(flags)
        return inputs

    def _seed_mrcal(self, focal: float):
        """mrcal-calibrate-cameras' seed for one focal estimate: seed_stereographic, then a geometry-only and a
        core-only solve of LENSMODEL_STEREOGRAPHIC. Returns (stereographic intrinsics (1, 4), frames, RMS [px])."""
        import mrcal

        intrinsics, _, frames = mrcal.seed_stereographic(
            imagersizes=self.imagersizes,
            focal_estimate=focal,
            indices_frame_camera=self.indices_frame_camera,
            observations=self.observations,
            object_spacing=self.spacing,
        )
        for core in (False, True):
            stats = mrcal.optimize(
                **self._inputs(
                    "LENSMODEL_STEREOGRAPHIC",
                    intrinsics,
                    frames,
                    do_optimize_intrinsics_core=core,
                    do_optimize_intrinsics_distortions=False,
                )
            )
        return intrinsics, frames, float(stats["rms_reproj_error__pixels"])

    def solve(self) -> None:
        """Seed, then solve core-only, then everything (the staging of mrcal-calibrate-cameras)."""
        import mrcal

        np = self.np
        t0 = time.perf_counter()
        start = self.p["intrinsics_start"]
        if start is not None:
            self.seed = "intrinsics_start"
            dist = start["dist"] + [0.0] * (self.n_dist - len(start["dist"]))
            intrinsics = np.array([[start["fx"], start["fy"], start["cx"], start["cy"], *dist]])
            # Board poses from the given model: the same monocular PnP seeding mrcal's CLI uses with --seed.
            Rt_cf = mrcal.estimate_monocular_calobject_poses_Rt_tocam(
                self.indices_frame_camera, self.observations, self.spacing, [(self.lensmodel, intrinsics[0])]
            )
            frames = mrcal.estimate_joint_frame_poses(
                Rt_cf, np.zeros((0, 4, 3)), self.indices_frame_camera, self.W, self.H, self.spacing
            )
            # Core only first (distortion held at the start values), so a rough start cannot send the
            # distortion off before the focal length and centre have settled.
            mrcal.optimize(**self._inputs(self.lensmodel, intrinsics, frames, do_optimize_intrinsics_distortions=False))
        else:
            focals = (
                [self.p["focal_estimate_px"]]
                if self.p["focal_estimate_px"]
                else [f * self.p["image_width"] for f in FOCAL_SEED_FACTORS]
            )
            best = None
            for focal in focals:
                try:
                    trial = self._seed_mrcal(focal)
                except Exception as e:  # noqa: BLE001 - a focal seed mrcal cannot use is skipped, not fatal
                    print(f"mrcal_calibrate: seed with focal {focal:.0f} px failed: {e}", file=sys.stderr)
                    continue
                if best is None or trial[2] < best[2]:
                    best = (*trial, focal)
            if best is None:
                raise RuntimeError(f"mrcal's seeding failed for every focal estimate {focals}")
            core, frames, _, focal = best
            self.seed = f"mrcal.seed_stereographic(focal_estimate={focal:.1f} px)"
            # Stereographic core -> the requested model, as mrcal-calibrate-cameras' expand_intrinsics(): the
            # distortions start at ~1e-6 (not exactly 0, which can sit on a degenerate gradient), with the rational
            # denominator terms k4 k5 k6 of OPENCV8+ pushed a further 1e-3 down, so the model starts as a plain
            # polynomial (the CLI means to; its [5:8] indexes the camera axis, a no-op for one camera).
            rng = np.random.default_rng(0)  # seeded: reruns give identical results
            dist = (rng.random((1, self.n_dist)) - 0.5) * 2e-6
            if self.n_dist >= 8:
                dist[:, 5:8] *= 1e-3
            intrinsics = np.concatenate([core, dist], axis=1)

        # Everything: intrinsics (core + distortion) and board poses, with outlier rejection as asked (mrcal's CLI
        # default: on) and always regularized at first: unregularized from the seed, the solve can wander off (with
        # OPENCV8 on the ChArUco set it ends at 11 px RMS), so, as mrcal-calibrate-cameras does, regularization is
        # dropped only for a last solve from the regularized optimum.
        self.inputs = self._inputs(
            self.lensmodel,
            intrinsics,
            frames,
            do_apply_outlier_rejection=self.p["outlier_rejection"],
            do_apply_regularization=True,
        )
        self.stats = mrcal.optimize(**self.inputs)
        if self.p["solve_calobject_warp"]:
            # mrcal-calibrate-cameras' final pass: also the board's flex (a 2-parameter parabolic warp).
            self.inputs.update(calobject_warp=np.zeros(2), do_optimize_calobject_warp=True)
            self.stats = mrcal.optimize(**self.inputs)
        if not self.p["regularization"]:
            self.inputs.update(do_apply_regularization=False)
            self.stats = mrcal.optimize(**self.inputs)
        self.solve_seconds = time.perf_counter() - t0
        intr = self.inputs["intrinsics"][0]
        # A focal length of a few pixels (or less) is no camera: the solve collapsed, e.g. on data that fit no board.
        if not np.all(np.isfinite(intr)) or min(intr[0], intr[1]) < 0.01 * max(self.imagersizes[0]):
            raise RuntimeError(
                f"the solve diverged (fx, fy = {intr[0]:.3g}, {intr[1]:.3g} px); check the ids, board "
                f"size and spacing against the detections"
            )

    def reprojection(self):
        """Inlier reprojection errors [px] by explicit reprojection: (N,) norms. Computed here rather than read from
        mrcal's residual vector so that the definition (OpenCV's: per point, unweighted) is unambiguous."""
        import mrcal

        np = self.np
        obj = mrcal.ref_calibration_object(self.W, self.H, self.spacing, calobject_warp=self.inputs["calobject_warp"])
        p_cam = mrcal.transform_point_rt(self.inputs["frames_rt_toref"][:, None, None, :], obj)
        q = mrcal.project(p_cam, self.lensmodel, self.inputs["intrinsics"][0])
        inlier = self.observations[..., 2] > 0
        return np.linalg.norm(q - self.observations[..., :2], axis=-1)[inlier]

    def covariance_intrinsics(self, sigma: float):
        """Covariance of all intrinsics [px^2 for the core] at 1-sigma pixel noise `sigma`, the board poses
        marginalised: mrcal's propagation (its uncertainty.html, _propagate_calibration_uncertainty), written here
        with mrcal's public pieces, since mrcal 2.2 offers no public call for parameter covariances:
            Var(b*) = sigma^2 inv(J*'J*) J*obs' J*obs inv(J*'J*)   (J*obs: board rows only, without regularization)
        in the packed (unitless) state b*, mapped to units through dF/db* = dF/db D (mrcal.unpack_state)."""
        import mrcal

        np = self.np
        _, x, J, factorization = mrcal.optimizer_callback(**self.inputs)
        if factorization is None:
            raise RuntimeError("mrcal could not factorise J'J (singular problem): no covariance")
        n_intr = 4 + self.n_dist
        dF_db = np.zeros((n_intr, J.shape[1]))
        i0 = mrcal.state_index_intrinsics(0, **self.inputs)
        dF_db[np.arange(n_intr), i0 + np.arange(n_intr)] = 1.0
        mrcal.unpack_state(dF_db, **self.inputs)  # gradient w.r.t. the packed state: the state is in the denominator
        A = factorization.solve_xt_JtJ_bt(dF_db)  # (n_intr, Nstate) = (inv(J*'J*) D dF/db')'
        n_obs = mrcal.num_measurements_boards(**self.inputs)
        if n_obs == J.shape[0]:
            cov = dF_db @ A.T  # no regularization rows: the sandwich collapses to inv(J*'J*)
        else:
            JA = J[:n_obs] @ A.T  # only the observations carry noise, not the regularization terms
            cov = JA.T @ JA
        return cov * sigma * sigma

    def estimated_sigma(self) -> float:
        """1-sigma noise of one coordinate [px] from the inlier residuals: mrcal's own estimate (as in
        mrcal.projection_uncertainty with observed_pixel_uncertainty=None)."""
        import mrcal

        return float(self.np.std(mrcal.residuals_chessboard(self.inputs, residuals=self.stats["x"]).ravel()))

    def projection_uncertainty(self, sigma: float):
        """mrcal.projection_uncertainty at the requested pixels: returns (uv_px, distance, worst, rms) [px]; the
        worst direction is sqrt of the larger eigenvalue of Var(q), the RMS sqrt(trace(Var(q)) / 2); None (JSON null)
        where the fitted model has no ray through the pixel (a polynomial fit folded over beyond the data)."""
        import mrcal

        np = self.np
        at = self.p["uncertainty_at"]
        if at is None:
            w, h = self.p["image_width"] - 1, self.p["image_height"] - 1
            uv = [[w / 2, h / 2], [0.0, 0.0], [w, 0.0], [0.0, h], [w, h]]
            # Median camera-to-board-origin distance: where this calibration was made, so the most meaningful range.
            distance = float(np.median(np.linalg.norm(self.inputs["frames_rt_toref"][:, 3:], axis=-1)))
        else:
            uv, distance = at["uv_px"], at["distance"]
        if not uv:
            return uv, distance, [], []
        model = mrcal.cameramodel(optimization_inputs=self.inputs, icam_intrinsics=0)
        q = np.array(uv, dtype=float)
        v = mrcal.unproject(q, *model.intrinsics(), normalize=True)
        # A polynomial OpenCV fit can fold over (stop growing with radius) beyond the data, so pixels out there have
        # no ray: mrcal then returns a zero vector. Keep only pixels whose ray projects back onto them.
        with np.errstate(invalid="ignore"):
            ok = np.linalg.norm(v, axis=-1) > 0.5
            ok[ok] &= np.linalg.norm(mrcal.project(v[ok], *model.intrinsics()) - q[ok], axis=-1) < 1e-3
        worst, rms = [None] * len(uv), [None] * len(uv)
        if ok.any():
            at_infinity = distance is None
            p_cam = v[ok] if at_infinity else v[ok] * distance
            cov = mrcal.projection_uncertainty(
                p_cam, model, atinfinity=at_infinity, what="covariance", observed_pixel_uncertainty=sigma
            )
            for k, w_, r_ in zip(
                np.flatnonzero(ok), mrcal.worst_direction_stdev(cov), np.sqrt((cov[..., 0, 0] + cov[..., 1, 1]) / 2)
            ):
                worst[k], rms[k] = float(w_), float(r_)
        return uv, distance, worst, rms


def _method_note(cal: Calibration, problem: dict, sigma: float, sigma_given: bool, distance) -> str:
    """OUT.json's method_note: one paragraph on the mrcal calls and on what the uncertainties include."""
    if cal.seed == "intrinsics_start":
        seed = (
            "intrinsics_start, board poses by mrcal.estimate_monocular_calobject_poses_Rt_tocam, then a core-only "
            "mrcal.optimize"
        )
    else:
        seed = (
            f"{cal.seed}, then LENSMODEL_STEREOGRAPHIC geometry-only and core-only mrcal.optimize solves, the core "
            f"expanded to {cal.lensmodel} with ~0 distortion (as mrcal-calibrate-cameras does)"
        )
    on = {True: "on", False: "off"}
    at = "at infinity (rotation only)" if distance is None else f"at range {distance:g} board units along the ray"
    return (
        f"mrcal {mrcal_version()}, {cal.lensmodel}, one stationary camera, {len(cal.views)} board poses. Seed: {seed}. "
        f"Final mrcal.optimize of all intrinsics and board poses: outlier rejection "
        f"{on[problem['outlier_rejection']]}, regularization "
        f"{'on' if problem['regularization'] else 'off (after a regularized solve to start from)'}, board "
        f"{'warp solved' if problem['solve_calobject_warp'] else 'flat'}. Undetected grid points enter with weight -1 "
        f"(mrcal's outlier marker). rms_reprojection_px is sqrt(mean |q_obs - q_proj|^2) over inlier points (OpenCV's "
        f"definition). The uncertainties propagate {'the given' if sigma_given else 'an estimated'} {sigma:.3g} px "
        f"per-coordinate observation noise{'' if sigma_given else ' (std of the inlier residuals, as mrcal does)'} "
        f"through the solve, Var(b) = sigma^2 inv(J'J) Jobs'Jobs inv(J'J) (only board observations are noisy, not "
        f"the regularization terms). intrinsics_sigma: square roots of the diagonal of Var(b)'s intrinsics block "
        f"(board poses marginalised), from mrcal.optimizer_callback's factorization. projection_uncertainty_px: "
        f"mrcal.projection_uncertainty(what='covariance') of the pixel's unprojection {at}; it includes the intrinsics "
        f"and the board poses (mrcal's mean-frames method: the point is held fixed in the mean of the board frames, so "
        f"pose noise correlated with the intrinsics counts), not board-geometry or lens-model error; worst = sqrt of "
        f"the larger eigenvalue of Var(q), rms = sqrt(trace/2)."
    )


def run(problem: dict) -> dict:
    """Calibrate `problem` (from load_input) with mrcal; returns OUT.json's content."""
    np_ = __import__("numpy")
    cal = Calibration(problem)
    cal.solve()

    err = cal.reprojection()
    if err.size and math.sqrt(float(np_.mean(err**2))) > RMS_WARNING_PX:
        print(
            f"mrcal_calibrate: warning: RMS reprojection {math.sqrt(float(np_.mean(err**2))):.1f} px: the model "
            f"does not fit the data (wrong ids, board size or spacing?)",
            file=sys.stderr,
        )
    given = problem["observed_pixel_uncertainty_px"]
    sigma = given if given is not None else cal.estimated_sigma()
    cov = cal.covariance_intrinsics(sigma)
    sd = np_.sqrt(np_.diag(cov))
    t0 = time.perf_counter()
    uv, distance, worst, rms = cal.projection_uncertainty(sigma)
    uncertainty_seconds = time.perf_counter() - t0

    intr = cal.inputs["intrinsics"][0]
    n_rejected = int(np_.count_nonzero(cal.observations[..., 2] < 0) - np_.count_nonzero(cal.missing))
    warp = cal.inputs["calobject_warp"]
    note = _method_note(cal, problem, sigma, given is not None, distance)
    return {
        "mrcal_version": mrcal_version(),
        "lensmodel": cal.lensmodel,
        "fx": float(intr[0]),
        "fy": float(intr[1]),
        "cx": float(intr[2]),
        "cy": float(intr[3]),
        "dist": [float(d) for d in intr[4:]],
        "rms_reprojection_px": float(np_.sqrt(np_.mean(err**2))),
        "max_reprojection_px": float(err.max()),
        "n_outliers": n_rejected,
        "n_missing": int(np_.count_nonzero(cal.missing)),
        "n_points_used": int(err.size),
        "n_views_used": len(cal.views),
        "views_dropped": cal.views_dropped,
        "observed_pixel_uncertainty_px": float(sigma),
        "observed_pixel_uncertainty_source": "given" if given is not None else "estimated from the inlier residuals",
        "intrinsics_sigma": {
            "fx": float(sd[0]),
            "fy": float(sd[1]),
            "cx": float(sd[2]),
            "cy": float(sd[3]),
            "dist": [float(s) for s in sd[4:]],
        },
        "projection_uncertainty_px": {"uv_px": uv, "distance": distance, "worst": worst, "rms": rms},
        "calobject_warp": None if warp is None else [float(w) for w in warp],
        "seed": cal.seed,
        "solve_seconds": round(cal.solve_seconds, 3),
        "uncertainty_seconds": round(uncertainty_seconds, 3),
        "method_note": note,
    }


def main(argv: list[str]) -> int:
    """Command line: IN.json OUT.json; see the module docstring for exit statuses."""
    if len(argv) != 3:
        print(f"usage: /usr/bin/python3 {argv[0]} IN.json OUT.json", file=sys.stderr)
        return 2
    try:
        import mrcal  # noqa: F401 - fail early, with the way to get it
    except ImportError as e:
        print(
            f"mrcal_calibrate: cannot import mrcal under {sys.executable} ({e}). It needs Debian's python3-mrcal "
            f"for /usr/bin/python3: run `bash scripts/setup_peers.sh`, and call this script with /usr/bin/python3 "
            f"(not the venv's python).",
            file=sys.stderr,
        )
        return 3
    try:
        out = run(load_input(argv[1]))
    except InputError as e:
        print(f"mrcal_calibrate: bad input {argv[1]}: {e}", file=sys.stderr)
        return 2
    except Exception as e:  # noqa: BLE001 - report mrcal's failure as one line, not a traceback
        print(f"mrcal_calibrate: the mrcal solve failed: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    try:
        with open(argv[2], "w", encoding="utf-8") as f:
            json.dump(out, f, indent=1)
            f.write("\n")
    except OSError as e:
        print(f"mrcal_calibrate: cannot write {argv[2]}: {e.strerror}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
