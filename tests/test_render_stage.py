"""Render stage behaviour: ROI vs full frame, reproducibility, EXR, sensor model, variant fallback, caching."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.camera.exposure import case_exposures
from pipeline.camera.model import CameraModel
from pipeline.config import SensorConfig, load_config, parse_config
from pipeline.errors import ConfigError
from pipeline.imaging.exr import read_exr, write_exr
from pipeline.imaging.render import cache, tracer
from pipeline.imaging.render.renderer import Renderer, check_camera
from pipeline.imaging.render.truth import disc_rim_pixels
from pipeline.imaging.sensor import apply_sensor, sensor_variance
from pipeline.stages import render as render_stage

from .render_helpers import REPO, disc_centroids_px, dump_on_failure, tiny_config


def _render(cfg, seed=0, roi=None, variant=None):
    renderer = Renderer(cfg, variant=variant)
    exposure = case_exposures(cfg, cfg.cases[0])[0]
    return renderer, renderer.render(exposure, np.random.SeedSequence(seed), roi=roi)


@pytest.mark.parametrize("variant", ["auto", "scalar_rgb"])
def test_roi_gives_the_same_target_pixels_as_full_frame(variant, tmp_path):
    cfg = tiny_config(spp=64, rotation_deg=(0.1, 0.1, 5.0))
    renderer, full = _render(cfg, roi=False, variant=variant)
    _, roi = _render(cfg, roi=True, variant=variant)
    assert roi.windows, "ROI mode should render windows"
    mask = np.zeros(full.image.shape, dtype=bool)
    for x0, y0, w, h, _ in roi.windows:
        mask[y0 : y0 + h, x0 : x0 + w] = True
    assert roi.samples < full.samples
    with dump_on_failure(tmp_path, full=full.image, roi=roi.image):
        # nothing bright outside the windows: the windows hold every target pixel
        assert not (full.image[~mask] > 0).any()
        if renderer.variant != "scalar_rgb":
            # JIT path: a pixel's samples depend only on (seed, pixel), so the pixels are identical
            assert np.array_equal(full.image[mask], roi.image[mask])
        else:
            # scalar path renders windows through mi.render crops (different sample streams): same geometry
            vis = full.truth["visible"]
            uv = np.column_stack([full.truth["u_px"], full.truth["v_px"]])[vis]
            d = disc_centroids_px(full.image, uv, 10.0) - disc_centroids_px(roi.image, uv, 10.0)
            assert np.abs(d).max() < 0.02  # two 64-spp renders, each ~0.003 px RMS sampling noise
            assert np.abs(full.image[mask].sum() - roi.image[mask].sum()) / full.image.sum() < 1e-3


def test_same_seed_same_variant_is_bitwise_identical_and_seeds_differ():
    cfg = tiny_config(spp=4, render={"sensor": {"white_e": 5000, "read_noise_e": 5, "bits": 12, "blur_sigma_px": 0.7}})
    _, a = _render(cfg, seed=7)
    _, b = _render(cfg, seed=7)
    _, c = _render(cfg, seed=8)
    assert np.array_equal(a.image, b.image)
    assert not np.array_equal(a.image, c.image)


def test_exr_round_trip_is_bitwise_and_writes_are_atomic(tmp_path, monkeypatch):
    rng = np.random.default_rng(0)
    img = rng.random((37, 53), dtype=np.float32)
    path = tmp_path / "image.exr"
    write_exr(path, img)
    back = read_exr(path)
    assert back.dtype == np.float32 and np.array_equal(back, img)

    import OpenEXR

    class Boom(RuntimeError):
        pass

    class KilledMidWrite:
        """Stands in for OpenEXR.File: leaves half a file behind, then dies."""

        def __init__(self, *args, **kwargs):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def write(self, _path):
            Path(_path).write_bytes(b"half a file")
            raise Boom("killed mid-write")

    failing_file = KilledMidWrite
    monkeypatch.setattr(OpenEXR, "File", failing_file)
    with pytest.raises(Boom):
        write_exr(path, np.zeros((5, 5), dtype=np.float32))
    monkeypatch.undo()
    assert np.array_equal(read_exr(path), img), "the old file must survive a failed write"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["image.exr"], "no temporary file may be left"


def test_sensor_model_statistics():
    rng = np.random.default_rng(1)
    flat = np.full((400, 400), 0.5, dtype=np.float32)
    s = SensorConfig(white_e=10000, read_noise_e=20, bits=None)
    out = apply_sensor(flat, s, rng)
    expected_var = (0.5 * 10000 + 20**2) / 10000**2  # Poisson + Gaussian, in radiance units
    assert out.mean() == pytest.approx(0.5, abs=3 * np.sqrt(expected_var / out.size))
    assert out.var() == pytest.approx(expected_var, rel=0.02)  # 160k samples: var's rel. SE ~0.35 %
    only_bits = SensorConfig(white_e=None, read_noise_e=0, bits=3)
    q = apply_sensor(np.linspace(0, 1, 1000, dtype=np.float32)[None], only_bits, rng)
    assert set(np.round(q.ravel() * 7, 6)) <= set(float(k) for k in range(8))
    spot = np.zeros((41, 41), dtype=np.float32)
    spot[20, 20] = 1.0
    blurred = apply_sensor(spot, SensorConfig(blur_sigma_px=2.0, white_e=None, read_noise_e=0, bits=None), rng)
    assert blurred.sum() == pytest.approx(1.0, rel=1e-5)
    vv, uu = np.mgrid[0:41, 0:41]
    assert (blurred * (uu - 20) ** 2).sum() == pytest.approx(4.0, rel=1e-3)
    ideal = SensorConfig(white_e=None, read_noise_e=0, bits=None)
    assert ideal.is_identity and not SensorConfig().is_identity
    assert np.array_equal(apply_sensor(flat, ideal, rng), flat)


def test_default_sensor_neither_clips_white_nor_censors_black():
    # white sits at 2/3 of the well and black on a pedestal: both keep the mean and the variance of the model
    rng = np.random.default_rng(2)
    s = SensorConfig()
    for level in (0.0, 1.0):
        out = apply_sensor(np.full((500, 500), level, dtype=np.float32), s, rng).astype(np.float64)
        var = float(sensor_variance(np.array([level]), s)[0])
        assert out.mean() == pytest.approx(level, abs=4 * np.sqrt(var / out.size)), level
        assert out.var() == pytest.approx(var, rel=0.02), level  # 250k samples: rel. SE ~0.3 %
    # above the well the pixel saturates at the ADC's full scale (full well / white = 1.5 here)
    bright = apply_sensor(np.full((10, 10), 2.0, dtype=np.float32), s, rng)
    assert np.allclose(bright, 1.5)
    # quantisation steps are of the full scale: 1.5 / 4095 in radiance
    q = np.unique(apply_sensor(np.linspace(0, 1, 4001, dtype=np.float32)[None], s.model_copy(update={
        "white_e": None, "read_noise_e": 0.0}), rng))  # fmt: skip
    assert np.allclose(np.diff(q) / (1.0 / 4095), np.round(np.diff(q) / (1.0 / 4095)), atol=1e-3)


def test_sensor_change_reapplies_the_sensor_without_tracing(tmp_path):
    """A run folder rendered with one sensor, then the config's sensor changed: the traced image is kept
    (linear hash), only the sensor is applied again, and the image is the one a full render gives."""
    ideal = tiny_config(spp=4)
    noisy = tiny_config(spp=4, render={"sensor": {"white_e": 2000, "read_noise_e": 5, "bits": 12}})
    exposure = case_exposures(ideal, ideal.cases[0])[0]
    folder = tmp_path / "a"
    made = []

    def get(config):
        def factory():
            made.append(1)
            return Renderer(config)

        return factory

    variant = Renderer(ideal).variant
    assert cache.update_exposure(folder, ideal, 0, 0, exposure, variant, False, get(ideal)) == "rendered"
    clean = read_exr(folder / "image.exr")
    assert not (folder / "linear.exr").exists()  # the ideal sensor's image is the linear render itself
    assert cache.update_exposure(folder, noisy, 0, 0, exposure, variant, False, get(noisy)) == "sensor"
    assert len(made) == 1, "a sensor change must not trace again"
    assert np.array_equal(read_exr(folder / "linear.exr"), clean)
    again = tmp_path / "b"
    assert cache.update_exposure(again, noisy, 0, 0, exposure, variant, False, get(noisy)) == "rendered"
    assert np.array_equal(read_exr(folder / "image.exr"), read_exr(again / "image.exr"))
    assert cache.update_exposure(folder, noisy, 0, 0, exposure, variant, False, get(noisy)) == "current"
    # and back: the noise-free image is restored from linear.exr
    assert cache.update_exposure(folder, ideal, 0, 0, exposure, variant, False, get(ideal)) == "sensor"
    assert np.array_equal(read_exr(folder / "image.exr"), clean)
    assert len(made) == 2


@pytest.mark.parametrize("rim", ["traced", "exact"])
@pytest.mark.parametrize("planes", [(0.0,), (0.0, 0.5, 1.0)])
def test_adaptive_base_pass_is_bitwise_a_full_pass_at_spp(planes, rim):
    """render_linear traces every pixel at 1 spp and only the pixels near a radiance change or a plate outline at
    spp: the image must be bitwise the one a full pass at spp, then the rim pass (and the exact rim pixels) gives,
    with fewer samples. Tilted camera; three planes so that near plates occlude far ones (the slivers that need
    the outlines, and occluded discs whose rims stay traced under rim: exact)."""
    cfg = tiny_config(spp=4, planes=planes, x=(0, 3, 1), rotation_deg=(0.3, 0.4, 5.0), station_xz=(1.3, 0.7),
                      render={"edge_spp": 64, "rim": rim})  # fmt: skip
    renderer = Renderer(cfg)
    if renderer.variant == "scalar_rgb":
        pytest.skip("the scalar fallback renders through mi.render")
    exposure = case_exposures(cfg, cfg.cases[0])[0]
    film = exposure.camera
    image, _, samples = renderer.render_linear(exposure, 99)
    scene, _ = renderer.aim(exposure)
    every = np.arange(film.width_px * film.height_px, dtype=np.uint32)
    full = renderer.trace_pixels(scene, every, 99, 4)
    plan = renderer.rim_plan(exposure)
    full[plan.traced_index] = renderer.trace_pixels(scene, plan.traced_index, 99 ^ tracer.EDGE_SEED_SALT, 64)
    full[plan.exact_index] = plan.exact_value
    rim_pixels = len(plan.traced_index) + len(plan.exact_index)
    # a scene in view: ~4 % of the pixels lit, ~500-800 rim pixels (three planes: one occlusion sliver that only
    # the plate outlines catch, measured)
    assert (full > 0).mean() > 0.02 and rim_pixels > 300
    if rim == "exact":
        # one plane: every rim exact; three planes: the occluded discs' rims traced, the others exact
        assert len(plan.exact_index) > 300 and (len(plan.traced_index) > 0) == (len(planes) > 1)
    assert np.array_equal(image.reshape(-1), full)
    assert samples < 0.6 * (4 * every.size + 60 * len(plan.traced_index))


def test_realisations_trace_the_rim_pixels_again_and_nothing_else(tmp_path):
    """rim: traced. An image-mode realisation is another photograph: the rim pixels (the only ones with sampling
    noise) are traced with the realisation's own seed, every other pixel is the render's, and the same k gives the same
    image. Noise-free sensor, so the traced values are seen as they are."""
    cfg = tiny_config(spp=4, render={"edge_spp": 64, "rim": "traced"})
    exposure = case_exposures(cfg, cfg.cases[0])[0]
    folder = tmp_path / "station1"
    get = cache.LazyRenderer(cfg)
    renderer = get()
    assert cache.update_exposure(folder, cfg, 0, 0, exposure, renderer.variant, False, get) == "rendered"
    rendered = read_exr(folder / "image.exr").reshape(-1)
    rim = np.zeros(rendered.size, dtype=bool)
    rim[disc_rim_pixels(renderer.obj, exposure, renderer.layout)] = True
    one, seconds = cache.realisation_image(folder, cfg, 0, 0, 1, get)
    again, _ = cache.realisation_image(folder, cfg, 0, 0, 1, get)
    two, _ = cache.realisation_image(folder, cfg, 0, 0, 2, get)
    one, two = one.reshape(-1), two.reshape(-1)
    assert seconds > 0 and np.array_equal(one, again.reshape(-1))
    assert np.array_equal(one[~rim], rendered[~rim]) and np.array_equal(two[~rim], rendered[~rim])
    # a rim pixel's 64-sample estimate of its covered fraction moves by a sample or two between seeds (about
    # half of them change at all: measured 54 %, 3 / 64 at most; a realisation that shared the render, 0 %)
    for other in (rendered, two):
        diff = one[rim] - other[rim]
        assert (diff != 0).mean() > 0.3
        assert np.abs(diff).max() <= 8 / 64
        # unbiased: the differences cancel over the ~500 rim pixels (sum within 5 of its standard errors)
        assert abs(diff.sum()) < 5 * np.sqrt(np.sum(diff**2))


def test_exact_realisations_draw_new_sensor_noise_and_keep_the_exact_rims(tmp_path):
    """rim: exact. Three planes, so that some discs are hidden in part and their rims stay traced. With a
    noise-free sensor a realisation is the render itself, bit for bit, apart from the measurable discs' rim
    pixels beside a plate outline (RimPlan.retrace_index, traced again with the realisation's seed); with the
    default sensor the same k gives the same image and another k another one, and the exact rim pixels differ
    from the render by sensor noise only (zero mean)."""
    cfg = tiny_config(spp=4, planes=(0.0, 0.5, 1.0), x=(0, 3, 1), rotation_deg=(0.3, 0.4, 5.0),
                      station_xz=(1.3, 0.7), render={"edge_spp": 64})  # fmt: skip
    exposure = case_exposures(cfg, cfg.cases[0])[0]
    folder = tmp_path / "station1"
    get = cache.LazyRenderer(cfg)
    renderer = get()
    if renderer.variant == "scalar_rgb":
        pytest.skip("the scalar fallback renders through mi.render")
    assert cache.update_exposure(folder, cfg, 0, 0, exposure, renderer.variant, False, get) == "rendered"
    rendered = read_exr(folder / "image.exr").reshape(-1)
    plan = renderer.rim_plan(exposure)
    assert len(plan.exact_index) > 300 and len(plan.traced_index) > len(plan.retrace_index)
    one, _ = cache.realisation_image(folder, cfg, 0, 0, 1, get)
    same = np.ones(rendered.size, dtype=bool)
    same[plan.retrace_index] = False
    assert np.array_equal(one.reshape(-1)[same], rendered[same])
    noisy = cfg.model_copy(update={"render": cfg.render.model_copy(update={"sensor": SensorConfig()})})
    folder_noisy = tmp_path / "noisy"
    get_noisy = cache.LazyRenderer(noisy)
    assert cache.update_exposure(folder_noisy, noisy, 0, 0, exposure, renderer.variant, False, get_noisy) in (
        "rendered", "sensor")  # fmt: skip
    linear = read_exr(folder_noisy / cache.linear_file(folder_noisy)).reshape(-1)
    one, _ = cache.realisation_image(folder_noisy, noisy, 0, 0, 1, get_noisy)
    again, _ = cache.realisation_image(folder_noisy, noisy, 0, 0, 1, get_noisy)
    two, _ = cache.realisation_image(folder_noisy, noisy, 0, 0, 2, get_noisy)
    assert np.array_equal(one, again) and not np.array_equal(one, two)
    lit = plan.exact_index[plan.exact_value > 0.5]
    # sensor noise on white: Poisson on white_e electrons, ~1/sqrt(white_e) of the radiance
    diff = one.reshape(-1)[lit] / linear[lit].clip(1e-6) - 1.0
    assert abs(diff.mean()) < 4 * diff.std() / np.sqrt(len(diff))


def test_config_errors_say_what_and_how_to_fix():
    with pytest.raises(ConfigError, match="power of two"):
        tiny_config(spp=6)
    with pytest.raises(ConfigError, match="needs white_e"):
        tiny_config(render={"sensor": {"white_e": None, "read_noise_e": 3}})
    with pytest.raises(ConfigError, match="saturation level and needs white_e"):
        tiny_config(render={"sensor": {"full_well_e": 20000}})
    cfg_data = yaml.safe_load((REPO / "configs" / "paper_table1.yaml").read_text())
    cfg_data["cameras"] = {"P-31": {"preset": "P-31", "distortion": {"k1": 1e-5}}}
    cfg = parse_config(cfg_data)
    with pytest.raises(ConfigError, match="rendered by the JIT tracer only"):
        check_camera(CameraModel.of(cfg.camera("P-31")), "scalar_rgb")
    check_camera(CameraModel.of(cfg.camera("P-31")), "llvm_ad_rgb")


_FALLBACK_SCRIPT = """
import sys, numpy as np
sys.path.insert(0, sys.argv[1])
from tests.render_helpers import tiny_config
from pipeline.camera.exposure import case_exposures
from pipeline.imaging.render.renderer import Renderer
cfg = tiny_config(spp=4)
r = Renderer(cfg)
res = r.render(case_exposures(cfg, cfg.cases[0])[0], np.random.SeedSequence(0))
print("VARIANT", r.variant, "VISIBLE", int(res.truth["visible"].sum()), "MAX", float(res.image.max()))
"""


def _fallback_run(libllvm: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=libllvm, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-c", _FALLBACK_SCRIPT, str(REPO)], env=env, capture_output=True,
                          text=True, timeout=600)  # fmt: skip


@pytest.mark.parametrize(
    "libllvm",
    ["/nonexistent/libLLVM-99.so", "/usr/lib/x86_64-linux-gnu/libLLVM-15.so"],
    ids=["missing-lib", "llvm15-aborts"],
)
def test_without_a_usable_libllvm_the_stage_renders_with_scalar(libllvm):
    """A fresh machine: no libLLVM 19, and LLVM 15 aborts the process at the first llvm render. The probe
    runs in a child, so the stage falls back to scalar_rgb with one warning line naming the fix."""
    if "15" in libllvm and not Path(libllvm).exists():
        pytest.skip("LLVM 15 is not installed here")
    proc = _fallback_run(libllvm)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "VARIANT scalar_rgb VISIBLE 6 MAX 1.0" in proc.stdout, proc.stdout + proc.stderr[-2000:]
    warnings = [ln for ln in proc.stderr.splitlines() if ln.startswith("warning: no usable libLLVM")]
    assert len(warnings) == 1 and "apt-get install -y libllvm19" in warnings[0], proc.stderr[-2000:]


def test_stage_writes_run_folder_reuses_and_overwrites(tmp_path):
    cfg_path = tmp_path / "tiny.yaml"
    cfg = tiny_config(spp=4)
    cfg_path.write_text(yaml.safe_dump(cfg.model_dump(mode="json")))
    out = tmp_path / "run"
    render_stage.main(load_config(cfg_path), out, show_progress=False)
    folder = out / "cases" / "t" / "station1"
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["image.exr", "image.png", "render.json", "truth.csv"]
    header = (folder / "truth.csv").read_text().splitlines()[0].split(",")
    assert header[:8] == ["target_id", "plane", "X_m", "Y_m", "Z_m", "u_px", "v_px", "visible"]
    img = read_exr(folder / "image.exr")
    assert img.shape == (320, 400) and img.dtype == np.float32
    stamp = json.loads((folder / "render.json").read_text())
    mtime = (folder / "image.exr").stat().st_mtime_ns

    render_stage.main(load_config(cfg_path), out, show_progress=False)  # same inputs: reused
    assert (folder / "image.exr").stat().st_mtime_ns == mtime
    assert set(json.loads((folder / "render.json").read_text())["files"]) == {"image.exr", "image.png", "truth.csv"}
    # a file changed on disk (shifted by one pixel) no longer matches its recorded sha256: rendered again
    write_exr(folder / "image.exr", np.roll(img, 1, axis=1))
    render_stage.main(load_config(cfg_path), out, show_progress=False)
    assert np.array_equal(read_exr(folder / "image.exr"), img)
    mtime = (folder / "image.exr").stat().st_mtime_ns
    render_stage.main(load_config(cfg_path), out, overwrite=True, show_progress=False)  # forced
    assert (folder / "image.exr").stat().st_mtime_ns != mtime
    assert np.array_equal(read_exr(folder / "image.exr"), img)  # and bitwise the same pixels

    changed = cfg.model_dump(mode="json")
    changed["render"]["seed"] = 5
    cfg_path.write_text(yaml.safe_dump(changed))
    render_stage.main(load_config(cfg_path), out, show_progress=False)  # a pixel-affecting change: re-rendered
    assert json.loads((folder / "render.json").read_text())["hash"] != stamp["hash"]

    (folder / "render.json").unlink()  # what a render killed before its stamp leaves behind
    render_stage.main(load_config(cfg_path), out, show_progress=False)
    assert (folder / "render.json").is_file()
    assert not [p for p in out.rglob("*.tmp*")]


def test_cli_render_subcommand(tmp_path):
    cfg_path = tmp_path / "tiny.yaml"
    cfg_path.write_text(yaml.safe_dump(tiny_config(spp=1).model_dump(mode="json")))
    env = dict(os.environ, PYTHONPATH=str(REPO))
    cmd = [
        sys.executable,
        "-m",
        "pipeline",
        "render",
        str(cfg_path),
        "--out",
        str(tmp_path / "run"),
        "--roi",
        "--quiet",
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "run" / "cases" / "t" / "station2" / "roi_windows.csv").is_file()
    bad = subprocess.run(cmd[:5] + ["--case", "nope", "--quiet"], env=env, capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "--case: expected names of the config's cases (t)" in bad.stderr
    assert "found ['nope']" in bad.stderr and "fix:" in bad.stderr
