"""Our calibration against its peers on the same detections: cv2.calibrateCamera (and cv2.stereoCalibrate for a
rig) and mrcal, printed side by side, with the figures issue 16's done-when lines ask for.

    python benchmarks/bench_photos.py [CONFIG ...]

Default configs: configs/photos/real_stereo.yaml and configs/photos/real_charuco.yaml. Each is measured and
adjusted as the photos command does (nothing written), then adjusted again with every board point as control, and
the image points that adjustment kept go to the peers with the same distortion model (k1 k2 p1 p2 k3; the aspect
fixed when b1 is not adjusted), each camera on its own for calibrateCamera and mrcal, the rig for stereoCalibrate:

- intrinsics c (fy), cx, cy: ours +- sigma, OpenCV's +- its stdDeviationsIntrinsics, mrcal's +- its sigma, and
  whether each peer lies inside our 95 % interval (|ours - peer| <= 1.96 sigma_ours);
- a rig's baseline and rotation against cv2.stereoCalibrate (intrinsics adjusted jointly, as ours);
- the projection uncertainty at the image centre and at the detection nearest a corner: ours (interior
  orientation, at sigma0_hat) against mrcal's (interior orientation and board poses, at the same pixel sigma);
- the check points' RMSE / predicted per axis with its interval.

mrcal runs under /usr/bin/python3 (`bash scripts/setup_peers.sh`); without it the mrcal columns say "n/a".
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
from peers.mrcal_client import calibrate_mrcal, mrcal_available

from pipeline.calibration.peers import Views, kept_views, opencv_camera, opencv_stereo
from pipeline.calibration.projection_uncertainty import network_projection_uncertainty_px, projection_uncertainty_px
from pipeline.calibration.tables import reprojection_rms_px
from pipeline.config_photos import load_photos_config
from pipeline.errors import PipelineError
from pipeline.stages import photos

REPO = Path(__file__).resolve().parent.parent
DEFAULT_CONFIGS = [REPO / "configs" / "photos" / "real_stereo.yaml", REPO / "configs" / "photos" / "real_charuco.yaml"]
Z95 = 1.959964


def _row(name: str, ours: float, s_ours: float, peers: list[tuple[float | None, float | None]]) -> str:
    cells = [f"{name:<10}", f"{ours:11.3f} ± {s_ours:6.3f}"]
    for value, s in peers:
        if value is None:
            cells.append(f"{'n/a':>30}")
            continue
        d = value - ours
        verdict = "inside" if abs(d) <= Z95 * s_ours else "OUTSIDE"
        cells.append(f"{value:11.3f} ± {s or 0:6.3f} {d / s_ours:+6.2f}σ {verdict:>7}")
    return "  ".join(cells)


def _mrcal(views: dict, size, board, cam: dict, sigma_px: float, at_uv: np.ndarray, distance: float,
           workdir: Path, stem: str) -> dict | None:  # fmt: skip
    """mrcal on the same points, started from our intrinsics, no outlier rejection or regularization (the same
    problem as ours), its uncertainty at our sigma0_hat."""
    if board.type == "circles" or not mrcal_available():
        return None
    problem = {
        "image_width": size[0], "image_height": size[1],
        "lensmodel": f"LENSMODEL_OPENCV{len(cam['distortion_coefficients'])}",
        "board": {"width": board.squares[0] - 1, "height": board.squares[1] - 1, "spacing": board.square_m},
        "views": [{"name": n, "ids": i.tolist(), "uv_px": uv.astype(float).tolist()}
                  for n, i, uv in zip(views.names, views.ids, views.uv_px)],
        "observed_pixel_uncertainty_px": sigma_px, "outlier_rejection": False, "regularization": False,
        "intrinsics_start": {"fx": cam["camera_matrix"][0][0], "fy": cam["camera_matrix"][1][1],
                             "cx": cam["cx_px"], "cy": cam["cy_px"], "dist": cam["distortion_coefficients"]},
        "uncertainty_at": {"uv_px": at_uv.tolist(), "distance": distance},
    }  # fmt: skip
    return calibrate_mrcal(problem, workdir, stem)


def _mono(config, base, m, workdir: Path) -> None:
    """Each camera on its own (no rig), all board points as control: ours against calibrateCamera and mrcal."""
    variant = config.model_copy(update={"rig": None})
    ad = photos.adjust(variant, base, m)
    board = config.test_field.board
    for c, name in enumerate(ad.names.cameras):
        cam = ad.summary["cameras"][name]
        size = m.sizes[name]
        views = kept_views(ad.cal, ad.photos, c)
        o = opencv_camera(views, size, fix_aspect="b1" not in cam["free"])
        ocv = {"c": o.k_matrix[1, 1], "cx": o.k_matrix[0, 2], "cy": o.k_matrix[1, 2], "sigma_c": o.sigma[1],
               "sigma_cx": o.sigma[2], "sigma_cy": o.sigma[3], "rms": o.rms}  # fmt: skip
        uv_all = np.concatenate(views.uv_px).astype(float)
        corner = uv_all[np.argmin(np.hypot(uv_all[:, 0], uv_all[:, 1]))]
        at = np.array([[(size[0] - 1) / 2, (size[1] - 1) / 2], corner])
        est = ad.cal.result.estimate
        distance = float(np.median([np.linalg.norm(est.photo_pose(p.station, p.member)[1]) for p in ad.photos
                                    if p.camera == c]))  # fmt: skip
        sigma = ad.summary["sigma0_px"]
        mr = _mrcal(views, size, board, cam, sigma, at, distance, workdir, f"{config.name}_{name}")
        ours_net = network_projection_uncertainty_px(ad.cal.result, ad.cal.network, c, at, distance)
        ours_io = projection_uncertainty_px(est.intrinsics[c], ad.cal.result.intrinsics_cov(c), at, distance)
        mine = ad.cal.network.camera_of_photo[ad.cal.network.photo] == c
        rms = reprojection_rms_px(ad.cal.result.residuals_px[mine])
        print(f"\n-- camera {name} alone ({len(views.names)} photos, {size[0]} x {size[1]} px): reprojection RMS ours "
              f"{rms:.3f}, OpenCV {ocv['rms']:.3f}" + (f", mrcal {mr['rms_reprojection_px']:.3f}" if mr else "")
              + " px")  # fmt: skip
        used = [p for p in m.measured if p.camera == name and not p.reason]
        every = Views([p.name for p in used], [p.station for p in used], [p.ids for p in used],
                      [m.field.world_m[p.ids].astype(np.float32) for p in used],
                      [p.uv_px.astype(np.float32) for p in used])  # fmt: skip
        o_all = opencv_camera(every, size, fix_aspect="b1" not in cam["free"])
        print(
            f"   OpenCV on every detection ({sum(len(i) for i in every.ids)} points, none rejected): c "
            f"{o_all.k_matrix[1, 1]:.3f}, cx {o_all.k_matrix[0, 2]:.3f}, cy {o_all.k_matrix[1, 2]:.3f} px, RMS "
            f"{o_all.rms:.3f} px"
        )
        print(f"{'':<10}  {'ours':>20}  {'OpenCV':>30}  {'mrcal':>30}")
        for label, key, okey, mkey in (("c [px]", "c_px", "c", "fy"), ("cx [px]", "cx_px", "cx", "cx"),
                                       ("cy [px]", "cy_px", "cy", "cy")):  # fmt: skip
            theirs = (mr[mkey], mr["intrinsics_sigma"][mkey]) if mr else (None, None)
            print(_row(label, cam[key], cam[f"sigma_{key}"], [(ocv[okey], ocv[f"sigma_{okey}"]), theirs]))
        for j, where in enumerate(("image centre", "data corner")):
            line = (f"   projection uncertainty at {where} ({at[j, 0]:.1f}, {at[j, 1]:.1f}) px, range {distance:.3g}: "
                    f"ours {ours_net[0][j]:.4f} px worst / {ours_net[1][j]:.4f} RMS (interior orientation alone: "
                    f"{ours_io[0][j]:.3f})")  # fmt: skip
            if mr:
                pu = mr["projection_uncertainty_px"]
                line += (f"; mrcal {pu['worst'][j]:.4f} / {pu['rms'][j]:.4f}; ours / mrcal "
                         f"{ours_net[0][j] / pu['worst'][j]:.3f}")  # fmt: skip
            print(line)


def _rig(config, base, m) -> None:
    """The rig, all board points as control: ours against cv2.stereoCalibrate (intrinsics adjusted jointly)."""
    ad = photos.adjust(config, base, m)
    for rig in ad.summary["rig"]:
        c0, c1 = ad.names.cameras.index(rig["reference"]), ad.names.cameras.index(rig["camera"])
        fixed = all("b1" not in ad.summary["cameras"][n]["free"] for n in (rig["reference"], rig["camera"]))
        cv = opencv_stereo(kept_views(ad.cal, ad.photos, c0), kept_views(ad.cal, ad.photos, c1),
                           m.sizes[rig["reference"]], fixed)  # fmt: skip
        d_rot = float(np.degrees(np.linalg.norm(cv2.Rodrigues(np.array(rig["R"]) @ cv.rotation.T)[0])))
        print(
            f"\n-- rig {rig['camera']} from {rig['reference']} ({cv.pairs} pairs, all points control): "
            f"reprojection RMS ours {ad.summary['reprojection_rms_px']:.3f}, cv2.stereoCalibrate {cv.rms:.3f} px"
        )
        print(
            f"   baseline ours {rig['baseline']:.5f} ± {rig['sigma_baseline']:.5f}, OpenCV {cv.baseline:.5f}: "
            f"{100 * (rig['baseline'] / cv.baseline - 1):+.3f} %"
        )
        print(
            f"   rotation ours {rig['rotation_deg']:.4f}° ± {rig['sigma_rotation_deg']:.4f}°, OpenCV "
            f"{cv.rotation_deg:.4f}°: the two rotations differ by {d_rot:.4f}°"
        )
        for name, k_cv in zip((rig["reference"], rig["camera"]), cv.k_matrices):
            cam = ad.summary["cameras"][name]
            print(
                f"   {name}: c ours {cam['c_px']:.3f} ± {cam['sigma_c_px']:.3f}, OpenCV {k_cv[1, 1]:.3f}; cx "
                f"{cam['cx_px']:.3f} / {k_cv[0, 2]:.3f}; cy {cam['cy_px']:.3f} / {k_cv[1, 2]:.3f} px"
            )


def bench(config_path: Path) -> None:
    config, base = load_photos_config(config_path)
    m = photos.measure(config, base, show_progress=False)
    ad = photos.adjust(config, base, m)
    s = ad.summary
    print(f"\n== {config.name}: {s['n_photos_used']} photos used, {s['n_photos_skipped']} skipped, "
          f"{s['n_image_points']} points ({s['n_rejected']} rejected); reprojection RMS {s['reprojection_rms_px']:.3f}"
          f" px, sigma0 {s['sigma0_px']:.3f} px")  # fmt: skip
    if "check_ratio" in s:
        lo, hi = s["check_ratio_interval"]
        print(f"   check points ({s['n_check_points']}): RMSE / predicted "
              + ", ".join(f"{a} {r:.2f} ({a_lo:.2f}-{a_hi:.2f})" for a, r, a_lo, a_hi in
                          zip("XYZ", s["check_ratio"], lo, hi)))  # fmt: skip
    if config.test_field.board is None:
        print("   (a surveyed field: no board for the peers)")
        return
    every = dataclasses.replace(m, field=dataclasses.replace(m.field, check=np.zeros(len(m.field.ids), bool)))
    with tempfile.TemporaryDirectory() as tmp:
        _mono(config, base, every, Path(tmp))
    if config.rig is not None:
        _rig(config, base, every)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("configs", nargs="*", type=Path, default=DEFAULT_CONFIGS)
    args = ap.parse_args()
    if not mrcal_available():
        print("mrcal: not importable by /usr/bin/python3 (bash scripts/setup_peers.sh); its columns say n/a")
    try:
        for path in args.configs:
            bench(path)
    except PipelineError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
