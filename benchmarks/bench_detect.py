"""Detection accuracy against the physical limit, and throughput.

    python benchmarks/bench_detect.py [--run RUN_DIR --config CONFIG] [--seeds 4] [--quick]

Part 1 (always, analytic images from pipeline/imaging/synthetic.py, known centres): for target radii spanning the
paper config (22 px at 45 m with the P-31 to ~100 px), noise-free |mean| and RMS error per axis (done-when:
<= 0.01 and <= 0.02 px), and with sensor noise the RMS error over the Cramér–Rao bound (done-when: <= 1.5).
The noise is the config's render.sensor when it has noise, else a stand-in sensor (20,000 e- for white of a
30,000 e- well, 10 e- read noise, 12 bits, blur 0.7 px) stated in the output. A tilted-plate line shows the
eccentricity before and after correction.
Part 2 (--paper, default "1:1,12:2,16:1" = case:station, or "all" for the 40 exposures, ~35 s each): full
frames of configs/paper_table1.yaml drawn analytically through each station's exact pinhole homographies
(farthest plates first, so nearer plates occlude), truth from the render stage's `truth_table`; noise-free
and with the sensor noise; found / visible, misidentified, false, bias, RMS / CRLB, MP/s.
Part 3 (with --run): the detect stage on a run folder of renders (e.g. the 40 exposures of
configs/paper_table1.yaml) and its done-when figures from detect_summary.csv (written by `pipeline detect`, and
by `pipeline run` from each exposure's precision.json: use --summary-only to read it without re-detecting);
--noise-free adds the detector on each exposure's noise-free linear.exr.
Throughput: megapixels per second of `detect_image` (load excluded) on the analytic images and, with --run,
on the renders.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from pipeline.camera.model import CameraModel  # noqa: E402
from pipeline.config import SensorConfig, TestObjectConfig, load_config  # noqa: E402
from pipeline.detect import bound  # noqa: E402
from pipeline.detect.detector import detect_image  # noqa: E402
from pipeline.detect.precision import evaluate  # noqa: E402
from pipeline.detect.table import read_truth  # noqa: E402
from pipeline.imaging import synthetic  # noqa: E402
from pipeline.imaging.sensor import apply_sensor, noise_model  # noqa: E402
from pipeline.testfield.plates import plate_layout  # noqa: E402

C_PX = 10_000.0
PITCH_MM = 0.01
STAND_IN = {"blur_sigma_px": 0.7, "white_e": 20_000.0, "full_well_e": 30_000.0, "read_noise_e": 10.0, "bits": 12}


def camera_of(c_px: float, cx_px: float, cy_px: float, shape: tuple[int, int]) -> CameraModel:
    """A distortion-free camera with principal distance c_px and principal point (cx_px, cy_px), OpenCV pixels,
    for images of `shape` (H, W) (10 um pixels: only the pixel values matter to the detector)."""
    h, w = shape
    pp_mm = ((cx_px - (w - 1) / 2) * PITCH_MM, ((h - 1) / 2 - cy_px) * PITCH_MM)
    return CameraModel(principal_distance_mm=c_px * PITCH_MM, pixel_pitch_mm=PITCH_MM, width_px=w, height_px=h,
                       principal_point_mm=pp_mm)  # fmt: skip


def grid(layout, radius_px, seed, blur, noise_fn, n=16):
    rng = np.random.default_rng(seed)
    shape, plates = synthetic.grid_of_plates(layout, list(range(n)), radius_px / layout.disc_radius_m, 4, rng)
    image = synthetic.synthetic_image(shape, layout, plates, blur_sigma_px=blur).astype(np.float64)
    if noise_fn is not None:
        image = noise_fn(image, rng)
    return image.astype(np.float32), plates, camera_of(C_PX, shape[1] / 2, shape[0] / 2, shape)


def errors(res, plates):
    truth = {p.marker_id: p.centre_px for p in plates}
    return np.array([[d.u_px - truth[d.target_id][0], d.v_px - truth[d.target_id][1]] for d in res.detections])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", default=None, help="run folder with renders (runs the detect stage on it)")
    ap.add_argument("--config", default=str(REPO / "configs" / "paper_table1.yaml"))
    ap.add_argument("--seeds", type=int, default=4, help="analytic images per radius (16 targets each)")
    ap.add_argument("--quick", action="store_true", help="two radii, two seeds")
    ap.add_argument("--paper", default="1:1,12:2,16:1", help="case:station list, 'all', or 'none'")
    ap.add_argument("--skip-analytic", action="store_true", help="skip part 1 (small analytic images)")
    ap.add_argument("--summary-only", action="store_true", help="with --run: read detect_summary.csv, do not re-detect")
    ap.add_argument(
        "--noise-free",
        action="store_true",
        help="with --run: also detect each exposure's noise-free linear.exr (in memory; the run folder is not "
        "touched) and print the noise-free figures",
    )
    ap.add_argument("--jobs", type=int, default=2, help="processes for --noise-free")
    ap.add_argument("--cases", default=None, help="with --noise-free: only these cases (comma-separated names)")
    args = ap.parse_args()

    config = load_config(args.config)
    layout = plate_layout(config.test_object if config else TestObjectConfig())
    sensor_cfg = getattr(getattr(config, "render", None), "sensor", None)
    blur, variance = bound.noise_model(config)
    if variance is None:
        sensor_cfg = SensorConfig(**STAND_IN)
        blur, variance = noise_model(sensor_cfg)
        source = f"stand-in sensor {STAND_IN} (the config has no sensor noise)"
    else:
        source = f"config sensor {sensor_cfg}"
    electronics = sensor_cfg.model_copy(update={"blur_sigma_px": 0.0})  # synthetic_image applies the blur

    def noise_fn(image, rng):
        # the render stage's sensor model after blur: shot and read noise, saturation, quantisation
        return apply_sensor(image, electronics, rng)

    if not args.skip_analytic:
        analytic(layout, args, blur, variance, noise_fn, source)
    if args.paper != "none":
        paper_exposures(config, layout, args.paper, blur, variance, noise_fn)
    if args.run:
        run_figures(args)
        if args.noise_free:
            noise_free_figures(args, config, layout)


def image_scale_error(res, truth, camera) -> tuple[float, float]:
    """Relative scale error of the image (u, v) against truth: the slope of detected - true on the distance
    from the principal point (a float32 camera model showed as -1.2e-7)."""
    tuv = {int(t): (u, v) for t, u, v in zip(truth["target_id"], truth["u_px"], truth["v_px"])}
    vis = {int(t) for t, ok in zip(truth["target_id"], truth["visible"]) if ok}
    d = np.array([[x.u_px, x.v_px, *tuv[x.target_id]] for x in res.detections if x.target_id in vis])
    if len(d) < 3:
        return float("nan"), float("nan")
    out = []
    for k, c in ((0, camera.cx_px), (1, camera.cy_px)):
        a = np.column_stack([np.ones(len(d)), d[:, 2 + k] - c])
        out.append(float(np.linalg.lstsq(a, d[:, k] - d[:, 2 + k], rcond=None)[0][1]))
    return out[0], out[1]


def _noise_free_one(config_path: str, case_name: str, folder: str) -> dict:
    """detect_image on one exposure's linear.exr against its truth (a separate process per exposure)."""
    from pipeline.camera.exposure import case_exposures
    from pipeline.imaging.exr import read_exr
    from pipeline.testfield.grid import build_test_object

    config = load_config(config_path)
    case = next(c for c in config.cases if c.name == case_name)
    layout = plate_layout(config.test_object)
    camera = case_exposures(config, case)[0].camera
    n_targets = len(build_test_object(config.test_object).target_id)
    folder = Path(folder)
    res = detect_image(read_exr(folder / "linear.exr"), layout, n_targets, camera=camera)
    truth = read_truth(folder / "truth.csv")
    e = evaluate(res, truth, camera.pixel_pitch_mm * 1e3)
    e["scale"] = image_scale_error(res, truth, camera)
    e["name"] = f"{case_name}/{folder.name[-1]}"
    return e


def noise_free_figures(args, config, layout) -> None:
    """The detector on the noise-free linear.exr of every exposure of a run (rendered with a sensor model),
    against truth: the bias and RMS of the detector plus what is left of the render's sampling noise."""
    from concurrent.futures import ProcessPoolExecutor

    run = Path(args.run)
    wanted = None if args.cases is None else set(args.cases.split(","))
    todo = [
        (args.config, case.name, str(folder))
        for case in config.cases
        if wanted is None or case.name in wanted
        for folder in sorted((run / "cases" / case.name).glob("station*"))
        # render.json is written last: an exposure still being rendered is left out
        if (folder / "linear.exr").is_file() and (folder / "render.json").is_file()
    ]
    print(f"\n# Noise-free renders (linear.exr) of {run}, {len(todo)} exposures, {args.jobs} processes")
    print("| case/station | found / visible | misid. | false | mean u, v px | RMS u, v px | scale u, v (1e-8) |")
    print("|---|---|---|---|---|---|---|")
    worst_mean = worst_rms = 0.0
    vis_total = found_total = bad_total = 0
    with ProcessPoolExecutor(args.jobs) as pool:
        for e in pool.map(_noise_free_one, *zip(*todo)):
            worst_mean = max(worst_mean, abs(e["mean_u_px"]), abs(e["mean_v_px"]))
            worst_rms = max(worst_rms, e["rms_u_px"], e["rms_v_px"])
            vis_total, found_total = vis_total + e["n_visible"], found_total + e["n_found"]
            bad_total += e["n_misidentified"] + e["n_false"]
            print(
                f"| {e['name']} | {e['n_found']}/{e['n_visible']} | {e['n_misidentified']} | "
                f"{e['n_false']} | {e['mean_u_px']:+.5f}, {e['mean_v_px']:+.5f} | "
                f"{e['rms_u_px']:.5f}, {e['rms_v_px']:.5f} | {e['scale'][0] * 1e8:+.1f}, {e['scale'][1] * 1e8:+.1f} |",
                flush=True,
            )
    if vis_total:
        print(
            f"noise-free: found {found_total} / {vis_total}, misidentified + false {bad_total}; worst |mean| "
            f"{worst_mean:.5f} px, worst RMS {worst_rms:.5f} px (done-when <= 0.01, <= 0.02)"
        )


def analytic(layout, args, blur, variance, noise_fn, source) -> None:
    radii = (22.0, 60.0) if args.quick else (22.0, 40.0, 60.0, 100.0)
    seeds = 2 if args.quick else args.seeds
    print(f"# Analytic images (imaging/synthetic.py, pixel-area integrated), {seeds} x 16 targets per line; {source}")
    print(
        "radius_px | noise-free mean u, v px | RMS u, v px || noisy RMS u, v px | CRLB px | RMS/CRLB | "
        "fit sigma px | MP/s"
    )
    mpix, secs = 0.0, 0.0
    for rho in radii:
        e0, e1, sig = [], [], []
        for seed in range(seeds):
            img, plates, cam = grid(layout, rho, seed, blur, None)
            t = time.perf_counter()
            res = detect_image(img, layout, 1000, camera=cam)
            secs += time.perf_counter() - t
            mpix += img.size / 1e6
            e0.append(errors(res, plates))
            img, plates, cam = grid(layout, rho, 100 + seed, blur, noise_fn)
            res = detect_image(img, layout, 1000, camera=cam)
            e1.append(errors(res, plates))
            sig += [math.sqrt(np.trace(d.cov_px2) / 2) for d in res.detections]
        e0, e1 = np.concatenate(e0), np.concatenate(e1)
        crlb = bound.crlb_disc_px(rho, 0.0, 1.0, blur, variance)
        rms1 = np.sqrt((e1**2).mean(axis=0))
        print(
            f"{rho:9.0f} | {e0[:, 0].mean():+.4f}, {e0[:, 1].mean():+.4f} | {np.sqrt((e0[:, 0] ** 2).mean()):.4f}, "
            f"{np.sqrt((e0[:, 1] ** 2).mean()):.4f} || {rms1[0]:.4f}, {rms1[1]:.4f} | {crlb:.4f} | "
            f"{math.sqrt((rms1**2).mean()) / crlb:.2f} | {np.sqrt(np.mean(np.square(sig))):.4f} | "
            f"{img.size / 1e6 / max(secs / (seeds * (radii.index(rho) + 1)), 1e-9):.1f}"
        )
    var1 = lambda mu: np.full_like(np.asarray(mu, float), 0.02**2)  # noqa: E731
    print("\n# Cramér–Rao bound: exact pixel-area Fisher information vs the independent rim integral (sigma_n 0.02)")
    for rho, b in ((22.0, 0.0), (22.0, 0.7), (60.0, 0.7), (40.0, 1.5)):
        ex = bound.crlb_disc_px(rho, 0.0, 1.0, b, var1)
        rim = math.sqrt(np.trace(bound.crlb_edge_integral_cov_px2((0.0, 0.0), (rho, rho), 0.0, b, 0.02)) / 2)
        diff = 100 * (ex / rim - 1)
        print(f"radius {rho:.0f} px, blur {b} px: exact {ex:.5f}, rim integral {rim:.5f} px ({diff:+.2f} %)")

    print("\n# Eccentricity of a tilted plate (radius 150 px, c 3000 px, blur 0.7), error |detected - true| px")
    for tilt in (10.0, 25.0, 40.0):
        shape = (510, 1110)
        ctr = (245.3, 255.37)
        plate = synthetic.PlateInstance(7, synthetic.tilted(ctr, 150 / layout.disc_radius_m, 3000.0, tilt, "vertical"))
        img = synthetic.synthetic_image(shape, layout, [plate], blur_sigma_px=0.7)
        cam = camera_of(3000.0, *ctr, shape)
        out = []
        for mode in ("none", "homography", "pose"):
            d = detect_image(img, layout, 600, camera=cam, eccentricity=mode).detections[0]
            out.append(f"{mode} {math.hypot(d.u_px - plate.centre_px[0], d.v_px - plate.centre_px[1]):.4f}")
        print(f"tilt {tilt:4.0f} deg: " + ", ".join(out))
    print(f"\nthroughput on analytic images: {mpix / secs:.1f} MP/s (detect_image, noise-free images)")


def run_figures(args) -> None:
    run = Path(args.run)
    wall = float("nan")
    if not args.summary_only:
        from pipeline.stages import detect as detect_stage

        t = time.perf_counter()
        detect_stage.main(load_config(args.config), run, show_progress=True)
        wall = time.perf_counter() - t
    if not (run / "detect_summary.csv").is_file():
        print(f"\n# {run}: no detect_summary.csv yet (the run writes it when every case is done)")
        return
    if True:
        with (run / "detect_summary.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        ok = [r for r in rows if not r["error"] and r.get("n_visible")]
        print(f"\n# Detect stage on {run}: {len(ok)} of {len(rows)} exposures measured, {wall:.1f} s")
        for r in rows:
            if r["error"]:
                print(f"  {r['case']}/{r['exposure']}: {r['error']}")
        if ok:
            vis = sum(int(r["n_visible"]) for r in ok)
            found = sum(int(r["n_found"]) for r in ok)
            print(f"found / visible: {found} / {vis} = {100 * found / vis:.2f} % (done-when >= 99 %)")
            print(
                f"misidentified: {sum(int(r['n_misidentified']) for r in ok)}, "
                f"false: {sum(int(r['n_false']) for r in ok)} (done-when 0, 0)"
            )
            f = lambda k: [float(r[k]) for r in ok if r.get(k)]  # noqa: E731
            print(
                f"worst |mean| per axis: {max(map(abs, f('mean_u_px') + f('mean_v_px'))):.4f} px; "
                f"worst RMS: {max(f('rms_u_px') + f('rms_v_px')):.4f} px"
            )
            if f("rms_over_crlb"):
                print(
                    f"RMS / CRLB: worst {max(f('rms_over_crlb')):.2f}, "
                    f"median {np.median(f('rms_over_crlb')):.2f} (done-when <= 1.5)"
                )
            mps = sum(float(r["megapixels_per_s"]) for r in ok) / len(ok)
            print(f"throughput on renders: {mps:.1f} MP/s mean (load + detect)")


def paper_exposures(config, layout, selection, blur, variance, noise_fn) -> None:
    from pipeline.camera.exposure import case_exposures
    from pipeline.imaging.render.truth import truth_table
    from pipeline.testfield.grid import build_test_object

    obj = build_test_object(config.test_object)
    if selection == "all":
        todo = [(c, k) for c in range(len(config.cases)) for k in range(2)]
    else:
        names = {c.name: i for i, c in enumerate(config.cases)}
        todo = [(names[a], int(b) - 1) for a, b in (item.split(":") for item in selection.split(","))]
    print(f"\n# Analytic full frames of {config.name} (blur {blur} px); noise-free | with sensor noise")
    print(
        "case/station | found/visible | misid | false | hidden acc. | |mean| max px | RMS max px || found/visible | "
        "misid | false | RMS px | CRLB px | RMS/CRLB | MP/s"
    )
    totals = np.zeros(6, dtype=int)
    worst = {"mean": 0.0, "rms": 0.0, "ratio": 0.0}
    for ci, ei in todo:
        case = config.cases[ci]
        exposure = case_exposures(config, case)[ei]
        film = exposure.camera
        truth = truth_table(obj, exposure, layout)
        plates = [p for p in synthetic.exposure_plates(exposure, obj.points_m)
                  if -400 < p.centre_px[0] < film.width_px + 600
                  and -400 < p.centre_px[1] < film.height_px + 400]  # fmt: skip
        clean = synthetic.synthetic_image((film.height_px, film.width_px), layout, plates, blur_sigma_px=blur, fine=16)
        crlb = lambda c, m: bound.crlb_disc_cov_px2(c, m, 0.0, 1.0, blur, variance)  # noqa: E731
        out = []
        for k, image in enumerate((clean, None)):
            if image is None:
                image = noise_fn(clean.astype(np.float64), np.random.default_rng(ci * 2 + ei)).astype(np.float32)
            t = time.perf_counter()
            res = detect_image(image, layout, len(obj.target_id), camera=film)
            sec = time.perf_counter() - t
            out.append((evaluate(res, truth, film.pixel_pitch_mm * 1e3, crlb if k else None), image.size / 1e6 / sec))
        (e0, _), (e1, mps) = out
        for j, e in enumerate((e0, e1)):
            totals[3 * j : 3 * j + 3] += [e["n_found"], e["n_visible"], e["n_misidentified"] + e["n_false"]]
        mean0 = max(abs(e0["mean_u_px"]), abs(e0["mean_v_px"]))
        rms0 = max(e0["rms_u_px"], e0["rms_v_px"])
        rms1 = math.sqrt(0.5 * (e1["rms_u_px"] ** 2 + e1["rms_v_px"] ** 2))
        worst["mean"], worst["rms"] = max(worst["mean"], mean0), max(worst["rms"], rms0)
        worst["ratio"] = max(worst["ratio"], e1.get("rms_over_crlb", float("nan")))
        print(
            f"{case.name}/{ei + 1} | {e0['n_found']}/{e0['n_visible']} | {e0['n_misidentified']} | {e0['n_false']} | "
            f"{e0['n_hidden_accepted']} | {mean0:.4f} | {rms0:.4f} || {e1['n_found']}/{e1['n_visible']} | "
            f"{e1['n_misidentified']} | {e1['n_false']} | {rms1:.4f} | {e1.get('crlb_px', float('nan')):.4f} | "
            f"{e1.get('rms_over_crlb', float('nan')):.2f} | {mps:.1f}",
            flush=True,
        )
    print(
        f"total noise-free: found {totals[0]}/{totals[1]} ({100 * totals[0] / max(totals[1], 1):.2f} %), "
        f"misidentified + false {totals[2]}; noisy: found {totals[3]}/{totals[4]}, misidentified + false {totals[5]}; "
        f"worst noise-free |mean| {worst['mean']:.4f} px, RMS {worst['rms']:.4f} px; "
        f"worst noisy RMS/CRLB {worst['ratio']:.2f}"
    )


if __name__ == "__main__":
    main()
