"""The detector on oblique targets: Mitsuba renders of a plane of targets seen at incidence 0, 15, 30 and 45°
(both photos of a pair turned by ±tilt about the vertical and rolled by ±κ, so the ellipses lie at any angle to
the pixel grid), detected with the camera's interior orientation and compared with truth. Per tilt: targets
found, misidentified, the mean error and the RMS error per axis in units of each detection's exact Cramér–Rao
bound (detect/bound.py), over every detection triangulation would use, and the RMS error on the same photographs
before the sensor's noise (the render's own error) in the same unit. Targets: RMS / CRLB <= 1.25 and
|mean| <= 0.2 CRLB on each axis at every tilt (the mean's standard error is printed beside it).

    python benchmarks/bench_oblique.py [--tilts 0 15 30 45] [--repeats 3] [--out outputs/bench-oblique]

Renders are kept in the output folder (content-hashed, so a second call only re-detects)."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from pipeline.camera.exposure import case_exposures
from pipeline.config import parse_config
from pipeline.detect.bound import crlb_of
from pipeline.detect.detector import detect_image
from pipeline.detect.precision import evaluate
from pipeline.detect.table import read_truth
from pipeline.imaging.exr import read_exr
from pipeline.stages import render
from pipeline.stages.case import case_dir
from pipeline.testfield.grid import build_test_object
from pipeline.testfield.plates import plate_layout

REPO = Path(__file__).resolve().parent.parent
DISTANCE_M = 10.0  # from the field centre: discs of ~31 px radius
CENTRE_M = np.array([1.0, 0.0, 1.5])


def config_for(tilt_deg: float, kappa_deg: float, repeats: int):
    """A one-plane field (5 x 13 targets of 0.1 m, 2 x 3 m: narrow, so that the incidence stays within ±6° of
    the nominal one) and `repeats` pairs of a 24 MP APS-C camera with a 24 mm lens aimed at its centre from 10 m
    at incidence ±tilt, rolled by ±kappa; each pair shifted by a few cm so that the discs fall on other sub-pixel
    phases."""
    cases = []
    for k in range(repeats):
        stations = []
        for sign in (1.0, -1.0):
            phi = math.radians(sign * tilt_deg)
            # phi turns the optical axis (-Y in the normal case) towards +X: stand back along the axis
            pos = CENTRE_M + DISTANCE_M * np.array([-math.sin(phi), math.cos(phi), 0.0])
            # and 2.5 mm apart along X, so that the two stations of the 0° pair are not one point (a config needs
            # a base of >= 1 mm): 0.01° of incidence at 10 m
            pos = pos + np.array([0.013 * k + 0.0025 * sign, 0.0, 0.021 * k])
            stations.append({"position_m": [float(x) for x in pos],
                             "rotation_deg": [0.0, sign * tilt_deg, sign * kappa_deg]})  # fmt: skip
        cases.append({"name": f"r{k}", "camera": "APS-C24", "stations": stations})
    return parse_config({
        "name": f"oblique_{tilt_deg:g}",
        "simulation": {"trials": 2, "seed": 7},
        "test_object": {"planes_y_m": [0.0], "x_m": {"start": 0, "stop": 2, "step": 0.5},
                        "z_m": {"start": 0, "stop": 3, "step": 0.25}, "target_diameter_m": 0.1},
        "cameras": {"APS-C24": {"principal_distance_mm": 24.0, "format_mm": [23.4, 15.6], "pixel_pitch_um": 3.9,
                                "principal_point_mm": [0.05, -0.03]}},
        "render": {"roi": True, "seed": int(tilt_deg)},
        "cases": cases,
    })  # fmt: skip


def measure(config, run_dir: Path) -> list[dict]:
    """evaluate() rows per exposure plus the raw (error / bound) per detection."""
    render.main(config, run_dir, show_progress=False)
    layout = plate_layout(config.test_object)
    obj = build_test_object(config.test_object)
    n_targets = len(obj.points_m)
    crlb = crlb_of(config)
    rows = []
    for ci, case in enumerate(config.cases):
        for exposure, name in zip(case_exposures(config, case), ("station1", "station2")):
            folder = case_dir(run_dir, config, ci) / name
            image = read_exr(folder / "image.exr")
            truth = read_truth(folder / "truth.csv")
            t0 = time.perf_counter()
            res = detect_image(image, layout, n_targets, camera=exposure.camera)
            row = evaluate(res, truth, exposure.camera.pixel_pitch_mm * 1e3, crlb)
            row["seconds"] = time.perf_counter() - t0
            tuv = {int(t): (u, v) for t, u, v in zip(truth["target_id"], truth["u_px"], truth["v_px"])}
            z = []
            for d in res.detections:
                bound = np.sqrt(np.diag(crlb(np.array([d.u_px, d.v_px]), d.m_px)))
                err = np.array([d.u_px, d.v_px]) - tuv[d.target_id]
                if np.hypot(*err) <= max(3.0, 0.5 * d.quality["radius_px"]):
                    z.append(err / bound)
            row["z"] = np.asarray(z).reshape(-1, 2)
            # the render's own error: the same photograph before the sensor (no shot or read noise)
            clean = detect_image(read_exr(folder / "linear.exr"), layout, n_targets, camera=exposure.camera)
            e0 = [np.array([d.u_px, d.v_px]) - tuv[d.target_id] for d in clean.detections if d.target_id in tuv]
            row["noise_free_px"] = np.asarray(e0).reshape(-1, 2)
            # incidence: the angle between the plate normal (+Y) and the line of sight, over the detected targets
            pts = obj.points_m[[d.target_id for d in res.detections]]
            sight = exposure.position_m - pts
            row["incidence_deg"] = np.degrees(np.arccos(sight[:, 1] / np.linalg.norm(sight, axis=1)))
            rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tilts", type=float, nargs="+", default=[0.0, 15.0, 30.0, 45.0])
    ap.add_argument("--kappa", type=float, default=20.0, help="roll of the photos, degrees (default 20)")
    ap.add_argument("--repeats", type=int, default=3, help="pairs per tilt (default 3)")
    ap.add_argument("--out", default=str(REPO / "outputs" / "bench-oblique"))
    args = ap.parse_args()
    print("| tilt | incidence | found / visible | misid. + false | mean u / CRLB | mean v / CRLB | RMS / CRLB u "
          "| RMS / CRLB v | worst exposure RMS / CRLB | CRLB px | noise-free RMS / CRLB | verdict |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for tilt in args.tilts:
        config = config_for(tilt, args.kappa, args.repeats)
        rows = measure(config, Path(args.out) / f"tilt-{tilt:g}")
        z = np.concatenate([r["z"] for r in rows])
        found, vis = sum(r["n_found"] for r in rows), sum(r["n_visible"] for r in rows)
        bad = sum(r["n_misidentified"] + r["n_false"] for r in rows)
        mean, se = z.mean(axis=0), z.std(axis=0, ddof=1) / math.sqrt(len(z))
        rms = np.sqrt((z * z).mean(axis=0))
        worst = max(r["rms_over_crlb"] for r in rows)
        ok = bool(np.all(rms <= 1.25) and np.all(np.abs(mean) <= 0.2) and bad == 0 and found == vis)
        inc = np.concatenate([r["incidence_deg"] for r in rows])
        crlb_px = float(np.sqrt(np.mean([r["crlb_px"] ** 2 for r in rows])))
        floor = float(np.sqrt(np.mean(np.concatenate([r["noise_free_px"] for r in rows]) ** 2)))
        print(f"| {tilt:g}° | {inc.min():.0f}-{inc.max():.0f}° | {found} / {vis} | {bad} "
              f"| {mean[0]:+.3f} ± {se[0]:.3f} | {mean[1]:+.3f} ± {se[1]:.3f} "
              f"| {rms[0]:.3f} | {rms[1]:.3f} | {worst:.2f} | {crlb_px:.5f} | {floor / crlb_px:.2f} "
              f"| {'ok' if ok else 'FAILS'} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
