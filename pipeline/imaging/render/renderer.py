"""The Renderer: photographs of the test field from any exposure, with exact truth. Deterministic for a seed
and variant; JIT variants trace explicit pixel lists (tracer.py), the scalar fallback uses mi.render."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ...camera.exposure import Exposure
from ...camera.model import CameraModel
from ...config import Config, RenderConfig
from ...errors import ConfigError
from ...testfield.grid import build_test_object
from ...testfield.plates import plate_layout, scene_description
from .. import sensor
from ..variant import set_variant
from . import tracer
from .disc_coverage import RimPlan, rim_plan
from .scene import Scenes
from .seeds import split_seed, tracing_seed
from .truth import plate_outline_pixels, roi_windows, truth_table


def check_camera(camera: CameraModel, variant: str) -> None:
    if camera.has_distortion and variant == "scalar_rgb":
        raise ConfigError(
            f"camera {camera.name}: expected no lens distortion with scalar_rgb, found k1..b2 = "
            f"{[camera.k1, camera.k2, camera.k3, camera.p1, camera.p2, camera.b1, camera.b2]}; lens distortion is "
            "rendered by the JIT tracer only (mi.render's sensor is a pure pinhole); fix: install libLLVM 19 "
            "(see docs/render.md) or set the coefficients to 0"
        )


@dataclass
class RenderResult:
    """image: (H, W) float32 linear after the sensor model; truth: TRUTH_COLUMNS arrays; windows: ROI crops
    (empty for full frame); seconds: time spent in mi.render; samples: camera samples traced."""

    image: np.ndarray
    truth: dict[str, np.ndarray]
    windows: list[tuple[int, int, int, int, int]]
    seconds_render: float
    samples: int
    extra: dict = field(default_factory=dict)


class Renderer:
    """One Mitsuba scene of the test object for a config, re-aimed and re-sized per exposure.

    The 600 plates are three shapes plus one analytic disk per target: a black backing mesh, a marker mesh
    whose emitter radiance is one atlas texture (nearest filter, one texel per module: sharp module edges at
    any image scale, so there is no texel-density limit), and white emitting disks (exact circles).
    """

    def __init__(self, config: Config, variant: str | None = None, warn=None):
        self.config = config
        self.render_config: RenderConfig = config.render
        self.mi, self.choice = set_variant(variant or config.render.variant, warn=warn)
        self.description = scene_description()
        self.obj = build_test_object(config.test_object)
        self.layout = plate_layout(config.test_object, self.description)
        self.scenes = Scenes(self.mi, self.render_config, self.obj, self.layout, self.description)
        # RimPlan.retrace_index per (exposure, windows): the same for every realisation of an exposure, and 2.5 s
        # to find on a 137 MP frame (the plate outlines over the whole frame), against ~0.1 s to trace it
        self._retrace: dict[tuple, np.ndarray] = {}

    def aim(self, exposure: Exposure):
        """(scene, params) of the exposure (Scenes.aim), checked against what this variant can render."""
        check_camera(exposure.camera, self.variant)
        return self.scenes.aim(exposure)

    @property
    def variant(self) -> str:
        return self.choice.variant

    def render_linear(self, exposure: Exposure, seed: int, windows=None, progress=None):
        """(H, W) float32 linear radiance, before the sensor model; `windows` None = full frame.
        Returns (image, seconds tracing, samples traced).

        JIT variants (llvm, cuda) trace an explicit list of pixels (`trace_pixels`): the whole frame in
        chunks, or only the pixels of the ROI windows, in one compiled kernel, and a pixel's samples depend
        only on (seed, pixel), so ROI and full frame give bitwise-identical target pixels. The scalar
        fallback uses mi.render with film crop windows (no JIT there, so no recompilation per window).
        """
        film = exposure.camera
        scene, params = self.aim(exposure)
        pixels = tracer.window_pixels(film, windows)
        if self.variant == "scalar_rgb":
            image, t_render, samples = self._render_scalar(scene, params, film, seed, windows, progress)
            plan = self.rim_plan(exposure, pixels)
            image.reshape(-1)[plan.exact_index] = plan.exact_value
            return image, t_render, samples
        rc = self.render_config
        image = np.zeros(film.height_px * film.width_px, dtype=np.float32)
        n_pix = image.size if pixels is None else len(pixels)
        outline = plate_outline_pixels(self.obj, exposure, self.layout)
        plan = self.rim_plan(exposure, pixels, outline)
        edge = plan.traced_index if rc.edge_spp > rc.spp else np.zeros(0, dtype=np.uint32)
        # Three passes, each replacing the last one's estimate of its pixels: every pixel at 1 spp; at spp only
        # the pixels near a radiance change in that image (a pixel whose 5 x 5 neighbourhood is one radiance
        # lies inside a flat region and is exact at any spp: the scene's features are >= 3 px across, the
        # smallest the marker modules at >= 6 px) or near a plate outline (occlusion slivers); the rim pixels
        # at edge_spp with their own seed; then the exact rim pixels (RimPlan) get their covered area. A pixel's
        # samples depend only on (seed, pixel, spp) and a flat pixel's mean of equal samples is that sample,
        # so the image is bitwise the one a full pass at spp gives (tested), for ~1/4 of the base samples.
        t_render, done = 0.0, 0
        total = n_pix * (1 + rc.spp) + len(edge) * rc.edge_spp  # until the second pass's size is known

        def trace(pix: np.ndarray | None, n: int, spp: int, pass_seed: int) -> None:
            nonlocal t_render, done
            chunk = max(1, tracer.CHUNK_SAMPLES // spp)
            for start in range(0, n, chunk):
                stop = min(start + chunk, n)
                idx = np.arange(start, stop, dtype=np.uint32) if pix is None else pix[start:stop]
                t0 = time.perf_counter()
                image[idx] = self.trace_pixels(scene, idx, pass_seed, spp)
                t_render += time.perf_counter() - t0
                done += (stop - start) * spp
                if progress is not None:
                    progress(min(done / total, 1.0))

        # ROI: the 1-spp pass also covers a 2-px ring around each window, so that the neighbourhood test sees
        # what a full frame would and ROI pixels stay bitwise the full frame's; the ring is cleared after it
        ring = None
        if pixels is not None and rc.spp > 1:
            grown = [(max(x0 - 2, 0), max(y0 - 2, 0), min(x0 + w + 2, film.width_px) - max(x0 - 2, 0),
                      min(y0 + h + 2, film.height_px) - max(y0 - 2, 0), t) for x0, y0, w, h, t in windows]  # fmt: skip
            wide = tracer.window_pixels(film, grown)
            ring = wide[~np.isin(wide, pixels, assume_unique=True)]
            trace(ring, len(ring), 1, seed)
        trace(pixels, n_pix, 1, seed)
        if rc.spp > 1:
            varied = tracer.near_radiance_change(image.reshape(film.height_px, film.width_px))
            varied |= outline
            varied = varied.reshape(-1)
            varied[edge] = False  # traced again below
            varied[plan.exact_index] = False  # given their exact value below
            again = np.flatnonzero(varied).astype(np.uint32)
            if pixels is not None:
                again = again[np.isin(again, pixels, assume_unique=True)]
            total = done + len(again) * rc.spp + len(edge) * rc.edge_spp
            trace(again, len(again), rc.spp, seed)
            if ring is not None:
                image[ring] = 0.0
        if len(edge):
            trace(edge, len(edge), rc.edge_spp, seed ^ tracer.EDGE_SEED_SALT)
        image[plan.exact_index] = plan.exact_value
        return image.reshape(film.height_px, film.width_px), t_render, done

    def rim_plan(self, exposure: Exposure, pixels: np.ndarray | None = None, outline=None,
                 exact: bool = True) -> RimPlan:  # fmt: skip
        """disc_coverage.rim_plan of the exposure under the config's `rim`, restricted to `pixels` (sorted flat
        indices; None: the whole frame); outline: plate_outline_pixels when already computed; exact=False: the
        traced pixels only (exact_index empty)."""
        plan = rim_plan(self.obj, exposure, self.layout, self.render_config.rim, self.description["radiance"],
                        outline, exact)  # fmt: skip
        return plan.restricted(pixels)

    def retrace_rims(self, linear: np.ndarray, exposure: Exposure, windows, seed: int) -> float:
        """Trace the rim pixels a realisation draws anew (RimPlan.retrace_index) of `linear` (H, W) float32 again,
        in place, at the rim pass's spp (the base spp when the rim pass is off) with tracing seed `seed`;
        windows: ROI windows or None. Returns seconds."""
        rc = self.render_config
        key = (exposure.camera, exposure.position_m.tobytes(), exposure.cam_from_object.tobytes(),
               tuple(windows) if windows else None)  # fmt: skip
        if key not in self._retrace:
            pixels = tracer.window_pixels(exposure.camera, windows)
            self._retrace[key] = self.rim_plan(exposure, pixels, exact=False).retrace_index
        edge = self._retrace[key]
        if not len(edge):  # exact rims: no measurable disc has sampling noise to draw anew
            return 0.0
        scene, _ = self.aim(exposure)
        t0 = time.perf_counter()
        spp = max(rc.spp, rc.edge_spp)
        linear.reshape(-1)[edge] = self.trace_pixels(scene, edge, seed ^ tracer.EDGE_SEED_SALT, spp)
        return time.perf_counter() - t0

    def trace_pixels(self, scene, pixel_index: np.ndarray, seed: int, spp: int | None = None) -> np.ndarray:
        """tracer.trace_pixels for the exposure last aimed at; spp defaults to the config's."""
        return tracer.trace_pixels(self.mi, scene, self.scenes.camera, self.scenes.world_from_cam, pixel_index,
                                   seed, spp or self.render_config.spp, self.render_config.sampler)  # fmt: skip

    def _render_scalar(self, scene, params, film, seed, windows, progress):
        mi, spp = self.mi, self.render_config.spp
        full = (0, 0, film.width_px, film.height_px, -1)
        boxes = [full] if windows is None else windows
        image = np.zeros((film.height_px, film.width_px), dtype=np.float32)
        t_render, samples = 0.0, 0
        try:
            for i, (x0, y0, w, h, _tid) in enumerate(boxes):
                self.scenes.crop(params, x0, y0, w, h)
                t0 = time.perf_counter()
                win = np.array(mi.render(scene, seed=seed + i, spp=spp), dtype=np.float32)[:, :, 0]
                t_render += time.perf_counter() - t0
                image[y0 : y0 + h, x0 : x0 + w] = win
                samples += w * h * spp
                if progress is not None:
                    progress((i + 1) / len(boxes))
        finally:
            self.scenes.crop(params, *full[:4])
        return image, t_render, samples

    def render(self, exposure: Exposure, seed_seq: np.random.SeedSequence, roi: bool | None = None, progress=None):
        """Render one exposure: linear image, sensor model, truth. Deterministic for a seed and variant."""
        rc = self.render_config
        roi = rc.roi if roi is None else roi
        mitsuba_seed, noise_seed = split_seed(seed_seq)
        seed = tracing_seed(mitsuba_seed)
        windows = roi_windows(self.obj, exposure, self.layout, rc.roi_margin_px) if roi else None
        linear, seconds, samples = self.render_linear(exposure, seed, windows, progress)
        image = linear
        if not rc.sensor.is_identity:
            image = sensor.sensor_image(linear, rc.sensor, np.random.default_rng(noise_seed), windows)
        truth = truth_table(self.obj, exposure, self.layout)
        extra = {"camera": exposure.camera, "seed": seed, "linear": linear}
        return RenderResult(image, truth, windows or [], seconds, samples, extra)
