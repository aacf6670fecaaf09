"""Render-stage benchmark: prints figures, asserts nothing.

    python benchmarks/bench_render.py            # everything below (about 6 minutes on 2 cores)
    python benchmarks/bench_render.py speed      # full frame and ROI: time, samples/s, peak memory, ratio
    python benchmarks/bench_render.py spp        # centroid error vs spp and sampler at the smallest scale
    python benchmarks/bench_render.py pitch      # marker decoding and disc size vs pixel pitch at the smallest scale
    python benchmarks/bench_render.py ids RUN    # decode every marker of a rendered run folder against truth.csv

`speed` renders case 1 station 1 of configs/paper_table1.yaml (11700 x 11700 px at 10 um, the largest film of
the 20 cases) with the default render settings, each mode in a fresh child process so that peak memory
(ru_maxrss) belongs to that mode alone. "stage" is Renderer.render (tracing, sensor model, truth); "bare" is
mi.render of the same scene object, film and spp; writes (EXR + PNG) are timed separately.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def _child(mode: str, case_index: int = 0) -> dict:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, __file__, "_child", mode, str(case_index)], env=env, capture_output=True,
                         text=True, check=True)  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def _run_child(mode: str, case_index: int) -> None:
    from pipeline.camera.exposure import case_exposures
    from pipeline.config import load_config
    from pipeline.imaging.exr import write_exr, write_png
    from pipeline.imaging.render.renderer import Renderer
    from pipeline.imaging.render.seeds import exposure_seed
    from pipeline.imaging.render.truth import roi_windows

    cfg = load_config(REPO / "configs" / "paper_table1.yaml")
    renderer = Renderer(cfg)
    exposure = case_exposures(cfg, cfg.cases[case_index])[0]
    film = exposure.camera
    seed = exposure_seed(cfg, case_index, 0)
    result: dict = {"variant": renderer.variant, "width_px": film.width_px, "height_px": film.height_px,
                    "spp": cfg.render.spp}  # fmt: skip
    if mode == "bare":
        scene, _ = renderer.aim(exposure)
        mi = renderer.mi
        np.array(mi.render(scene, seed=0, spp=cfg.render.spp))  # compile once, like the stage's warm-up
        t0 = time.perf_counter()
        img = np.array(mi.render(scene, seed=1, spp=cfg.render.spp))
        result["seconds"] = time.perf_counter() - t0
        result["samples"] = film.width_px * film.height_px * cfg.render.spp
        del img
    elif mode == "bare_windows":
        # plain Mitsuba ROI: one mi.render per film crop window (each new crop size compiles a new kernel)
        scene, params = renderer.aim(exposure)
        windows = roi_windows(renderer.obj, exposure, renderer.layout, cfg.render.roi_margin_px)
        sample = windows[:: max(1, len(windows) // 20)][:20]
        t0 = time.perf_counter()
        samples = 0
        for x0, y0, w, h, _ in sample:
            renderer.scenes.crop(params, x0, y0, w, h)
            np.array(renderer.mi.render(scene, seed=1, spp=cfg.render.spp))
            samples += w * h * cfg.render.spp
        per_window = (time.perf_counter() - t0) / len(sample)
        result.update(seconds=per_window * len(windows), samples=samples * len(windows) / len(sample),
                      windows=len(windows), measured_windows=len(sample))  # fmt: skip
    else:
        roi = mode == "roi"
        renderer.render(exposure, seed, roi=roi)  # warm-up: JIT compilation, scene build
        t0 = time.perf_counter()
        res = renderer.render(exposure, seed, roi=roi)
        stage_times = [time.perf_counter() - t0]
        result["seconds_tracing"] = res.seconds_render
        result["samples"] = res.samples
        result["windows"] = len(res.windows)
        t1 = time.perf_counter()
        tmp = REPO / ".bench_tmp"
        tmp.mkdir(exist_ok=True)
        write_exr(tmp / "image.exr", res.image)
        result["seconds_write_exr"] = time.perf_counter() - t1
        t1 = time.perf_counter()
        write_png(tmp / "image.png", res.image)
        result["seconds_write_png"] = time.perf_counter() - t1
        for p in tmp.iterdir():
            p.unlink()
        tmp.rmdir()
        del res
        # the stage's own peak, before any bare mi.render runs in this process
        result["peak_rss_gb_stage"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
        if not roi:
            # interleave stage and bare mi.render so that load from other jobs hits both alike; min of each
            scene, _ = renderer.aim(exposure)
            mi = renderer.mi
            np.array(mi.render(scene, seed=0, spp=cfg.render.spp))  # warm-up
            bare_times = []
            for k in range(2):
                t0 = time.perf_counter()
                np.array(mi.render(scene, seed=1 + k, spp=cfg.render.spp))
                bare_times.append(time.perf_counter() - t0)
                if k == 0:
                    t0 = time.perf_counter()
                    renderer.render(exposure, seed, roi=False)
                    stage_times.append(time.perf_counter() - t0)
            result["seconds_bare_interleaved"] = min(bare_times)
        result["seconds"] = min(stage_times)
    result["peak_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    print(json.dumps(result))


def speed() -> None:
    full, roi, bare = _child("full"), _child("roi"), _child("bare")
    bare_win = _child("bare_windows")
    print(
        f"case 1 station 1: {full['width_px']} x {full['height_px']} px, spp {full['spp']}, variant {full['variant']}"
    )
    print(f"{'mode':<28}{'s / image':>10}{'Msamples/s':>12}{'peak GB':>9}{'ratio':>8}   notes")
    ratio_full = full["seconds"] / full["seconds_bare_interleaved"]
    for name, r, ratio in (
        ("full frame (stage)", full, ratio_full),
        ("ROI (stage)", roi, roi["seconds"] / bare_win["seconds"]),
    ):
        print(
            f"{name:<28}{r['seconds']:>10.2f}{r['samples'] / r['seconds'] / 1e6:>12.1f}{r['peak_rss_gb_stage']:>9.2f}"
            f"{ratio:>8.2f}   + write EXR {r['seconds_write_exr']:.2f} s, PNG {r['seconds_write_png']:.2f} s"
            + (f"; {r['windows']} windows" if r["windows"] else "")
        )
    print(
        f"{'full frame (bare mi.render)':<28}{bare['seconds']:>10.2f}{bare['samples'] / bare['seconds'] / 1e6:>12.1f}"
        f"{bare['peak_rss_gb']:>9.2f}{1.0:>8.2f}   own process; the ratio above uses "
        f"{full['seconds_bare_interleaved']:.2f} s, timed interleaved with the stage"
    )
    print(
        f"{'ROI (bare mi.render crops)':<28}{bare_win['seconds']:>10.2f}"
        f"{bare_win['samples'] / bare_win['seconds'] / 1e6:>12.1f}{bare_win['peak_rss_gb']:>9.2f}{1.0:>8.2f}"
        f"   reference for the ROI ratio: {bare_win['measured_windows']} of {bare_win['windows']} windows timed, "
        "scaled"
    )
    print(f"ROI speed-up over full frame (stage): {full['seconds'] / roi['seconds']:.1f}x")


def spp_table() -> None:
    """Worst and RMS centroid - projection at the smallest disc of the 20 cases (case 1 plane 1: 45 m, c = 100
    mm, 10 um -> radius 22.2 px), over 8 seeds x 2 targets, per spp and sampler; and tracing time per Mpx."""
    from pipeline.camera.exposure import case_exposures
    from pipeline.imaging.render.renderer import Renderer
    from tests.render_helpers import disc_centroids_px, tiny_config

    print("spp  sampler      rim spp   RMS px   worst px   s per Mpx (tracing)")
    rows = [(spp, sampler, 0) for sampler in ("net", "independent") for spp in (1, 2, 4, 8, 16, 64)]
    rows += [(4, "net", 256), (4, "net", 1024), (4, "net", 4096)]
    for spp, sampler, edge_spp in rows:
        cfg = tiny_config(distance_m=45.0, principal_point_mm=(0.0, 0.0), x=(0, 1, 1), z=(0, 0, 2),
                          station_xz=(0.6, 0.0), format_mm=(12.0, 6.0), spp=spp,
                          render={"sampler": sampler, "edge_spp": edge_spp})  # fmt: skip
        renderer = Renderer(cfg)
        exposure = case_exposures(cfg, cfg.cases[0])[0]
        errs, secs, pix = [], 0.0, 0
        for s in range(8):
            res = renderer.render(exposure, np.random.SeedSequence(100 + s))
            vis = res.truth["visible"]
            uv = np.column_stack([res.truth["u_px"], res.truth["v_px"]])[vis]
            errs.append(disc_centroids_px(res.image, uv, 22.2) - uv)
            secs += res.seconds_render
            pix += res.image.size
        e = np.concatenate(errs)
        print(
            f"{spp:>3}  {sampler:<12}{edge_spp or '-':>8}{np.sqrt((e**2).mean()):>9.4f}{np.abs(e).max():>10.4f}"
            f"{secs / pix * 1e6:>12.3f}"
        )


def pitch_table() -> None:
    """Smallest scale (case 1 plane 1, 45 m, c = 100 mm): disc radius and module size in pixels, and how many
    of 10 markers cv2.aruco decodes (correct id, none wrong), per pixel pitch."""
    import cv2

    from pipeline.camera.exposure import case_exposures
    from pipeline.config import SensorConfig
    from pipeline.imaging.exr import display_png
    from pipeline.imaging.render.renderer import Renderer
    from pipeline.imaging.sensor import apply_sensor
    from tests.render_helpers import tiny_config

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_1000)
    detector = cv2.aruco.ArucoDetector(dictionary, cv2.aruco.DetectorParameters())
    print("pitch um  disc radius px  px per module  decoded/10  wrong  noisy decoded/10  full-frame Mpx (P-31, 117 mm)")
    for pitch in (5.0, 7.5, 10.0, 15.0, 20.0, 30.0):
        cfg = tiny_config(distance_m=45.0, principal_point_mm=(0.0, 0.0), x=(0, 4, 1), z=(0, 2, 2),
                          station_xz=(2.2, 1.0), format_mm=(12.0, 8.0), spp=4)  # fmt: skip
        data = cfg.model_dump(mode="json")
        data["cameras"]["tiny"]["pixel_pitch_um"] = pitch
        from pipeline.config import parse_config

        cfg = parse_config(data)
        renderer = Renderer(cfg)
        exposure = case_exposures(cfg, cfg.cases[0])[0]
        res = renderer.render(exposure, np.random.SeedSequence(0))
        _c, ids, _r = detector.detectMarkers(display_png(res.image))
        found = [] if ids is None else [int(i) for i in ids.ravel()]
        # on the sensor and unoccluded, whatever the marker's size: truth's `visible` (measurable) also asks for a
        # marker the detector can decode, which is what this table measures
        t = res.truth
        shown = t["in_image"] & ~t["disc_occluded"] & ~t["marker_occluded"]
        expected = set(int(i) for i in t["target_id"][shown])
        # a plausible sensor: 0.7 px blur, 10k e- for white of a 15k e- well, 10 e- read noise, 12 bits
        noisy_sensor = SensorConfig(blur_sigma_px=0.7, white_e=10000, full_well_e=15000, read_noise_e=10, bits=12)
        noisy = apply_sensor(res.image, noisy_sensor, np.random.default_rng(0))
        _c, nids, _r = detector.detectMarkers(display_png(noisy))
        nfound = set() if nids is None else set(int(i) for i in nids.ravel())
        scale = 45.0 / 100.0 * pitch  # mm on the object per pixel
        print(f"{pitch:>8.1f}{100.0 / scale:>16.1f}{30.0 / scale:>15.2f}"
              f"{len(set(found) & expected):>8}/{len(expected):<3}"
              f"{len(set(found) - expected):>6}{len(nfound & expected):>13}/{len(expected):<3}"
              f"{(117 / (pitch * 1e-3)) ** 2 / 1e6:>16.0f}")  # fmt: skip


def ids_check(run_dir: str) -> None:
    """cv2.aruco on every image.png of a run folder, against truth.csv and the run's config.resolved.yaml.

    decoded: visible targets whose id is found; wrong: an id found more than 3 px from where that id's marker
    centre projects (a misidentification); partial: ids found of targets that are not `visible` (disc partly
    hidden or outside the image, marker readable). The detector parameters allow markers down to ~1/300 of
    the image side: OpenCV's default minMarkerPerimeterRate 0.03 drops every marker smaller than ~90 px on an
    11700 px frame, i.e. all of them at the smallest scale.
    """
    import csv

    import cv2

    from pipeline.camera.exposure import case_exposures
    from pipeline.config import load_config
    from pipeline.imaging.render.cache import exposure_name
    from pipeline.testfield.grid import build_test_object
    from pipeline.testfield.plates import plate_layout

    run = Path(run_dir)
    cfg = load_config(run / "config.resolved.yaml")
    renderer_layout = plate_layout(cfg.test_object)
    obj = build_test_object(cfg.test_object)
    marker_pts = obj.points_m.copy()
    marker_pts[:, 0] += renderer_layout.marker_centre_m[0]
    marker_pts[:, 2] += renderer_layout.marker_centre_m[1]
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_1000)
    params = cv2.aruco.DetectorParameters()
    params.minMarkerPerimeterRate = 0.003
    detector = cv2.aruco.ArucoDetector(dictionary, params)
    totals = np.zeros(4, dtype=int)
    print("exposure          visible  decoded  wrong  partial")
    for case in cfg.cases:
        for ei, exposure in enumerate(case_exposures(cfg, case)):
            folder = run / "cases" / case.name / exposure_name(ei)
            if not (folder / "image.png").is_file():
                continue
            img = cv2.imread(str(folder / "image.png"), cv2.IMREAD_GRAYSCALE)
            rows = list(csv.DictReader(open(folder / "truth.csv")))
            vis = {int(r["target_id"]) for r in rows if r["visible"] == "1"}
            expected_uv, _ = exposure.project_px(marker_pts)
            corners, ids, _r = detector.detectMarkers(img)
            found, wrong = set(), 0
            for c, i in zip(corners or [], [] if ids is None else ids.ravel()):
                i = int(i)
                ok = 0 <= i < len(obj.points_m) and np.hypot(*(c[0].mean(axis=0) - expected_uv[i])) <= 3.0
                if ok:
                    found.add(i)
                wrong += not ok
            row = np.array([len(vis), len(found & vis), wrong, len(found - vis)])
            totals += row
            print(f"{case.name + '/' + exposure_name(ei):<18}{row[0]:>7}{row[1]:>9}{row[2]:>7}{row[3]:>9}")
    print(f"all: {totals[1]} of {totals[0]} visible targets decoded, {totals[2]} misidentified, {totals[3]} partial")


if __name__ == "__main__":
    args = sys.argv[1:]
    if args and args[0] == "_child":
        _run_child(args[1], int(args[2]))
    elif args and args[0] == "ids":
        ids_check(args[1])
    else:
        which = args or ["pitch", "spp", "speed"]
        for w in which:
            {"speed": speed, "spp": spp_table, "pitch": pitch_table}[w]()
            print()
