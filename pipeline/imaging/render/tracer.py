"""The tracer: box-filtered radiance of an explicit list of pixels, bitwise reproducible, and the adaptive
passes that make a frame from it (1 spp everywhere, spp near radiance changes, edge_spp on disc rims)."""

from __future__ import annotations

import math

import numpy as np

from ...camera.model import CameraModel, undistort_film_mm

# Samples traced per JIT kernel launch: bounds memory (~40 B per sample) and paces the progress bar.
CHUNK_SAMPLES = 1 << 23
# Lanes per block the LLVM backend loads at once (AVX-512: 16 x 32 bit), with margin: arrays handed to Dr.Jit
# are padded to whole blocks (padded_for_jit).
_LANE_BLOCK = 64
# Mixed into the seed of the disc-rim pass so that its samples are independent of the first pass's.
EDGE_SEED_SALT = 0x2545F491


def padded_for_jit(values: np.ndarray) -> np.ndarray:
    """(m,) copy of `values` (n,) padded with zeros to whole blocks of _LANE_BLOCK lanes.

    Why: Dr.Jit reads a NumPy array in place, and a kernel compiled for one size and launched again for a
    smaller one whose length is not a whole number of blocks loads its last block whole, past the array's end.
    Where that crosses into an unmapped page the process dies (SIGSEGV, no Python exception): the ROI render of
    paper case 11 (9,171,960 pixels: a launch of 2^23, then one of 783,352 = 16 k + 8 ending 32 bytes before a
    page boundary) killed two runs. tests/test_tracer_memory.py reproduces it on a guarded page."""
    padded = np.zeros(-(-len(values) // _LANE_BLOCK) * _LANE_BLOCK, dtype=values.dtype)
    padded[: len(values)] = values
    return padded


def _pcg(v):
    """PCG-RXS-M-XS 32-bit hash on Dr.Jit UInt32 arrays (wraps modulo 2^32)."""
    state = v * 747796405 + 2891336453
    word = ((state >> ((state >> 28) + 4)) ^ state) * 277803737
    return (word >> 22) ^ word


def _bit_reverse(v, bits: int):
    """The low `bits` bits of Dr.Jit UInt32 array v in reverse order (v < 2^bits)."""
    if bits == 0:
        return v & 0
    v = ((v >> 1) & 0x55555555) | ((v & 0x55555555) << 1)
    v = ((v >> 2) & 0x33333333) | ((v & 0x33333333) << 2)
    v = ((v >> 4) & 0x0F0F0F0F) | ((v & 0x0F0F0F0F) << 4)
    v = ((v >> 8) & 0x00FF00FF) | ((v & 0x00FF00FF) << 8)
    v = (v >> 16) | (v << 16)
    return v >> (32 - bits)


def ray_directions(mi, world_from_cam: np.ndarray, c_px: float, x_px, z_px):
    """Unit world directions (mi.Vector3f) of the pinhole rays through ideal film points (x_px, z_px): Dr.Jit
    Float64 arrays of offsets from the principal point in pixels, z up; world_from_cam (3, 3), c_px the
    principal distance in pixels. Direction = world_from_cam @ (x_px, -c_px, z_px), normalised.

    Computed in float64 and only the unit vector rounded to float32. With float32 constants, c = 35 mm / 6 um =
    5833.33 px rounded to float32 scaled a 24 MP frame by 2.8e-8 (0.00005 px at its edges, measured), and the
    rounded entries of a convergent camera's rotation shifted its image by up to 0.00006 px: fixed errors of
    0.15-0.3 of the detector's bound there. The rounding of an exactly computed direction differs from sample
    to sample and averages out over a pixel's samples (tests/test_render_geometry.py)."""
    import drjit as dr

    r = np.asarray(world_from_cam, dtype=float).tolist()  # Python floats: exact float64 literals
    c = float(c_px)
    d = dr.normalize(mi.Vector3d(
        r[0][0] * x_px - r[0][1] * c + r[0][2] * z_px,
        r[1][0] * x_px - r[1][1] * c + r[1][2] * z_px,
        r[2][0] * x_px - r[2][1] * c + r[2][2] * z_px,
    ))  # fmt: skip
    return mi.Vector3f(mi.Float(d.x), mi.Float(d.y), mi.Float(d.z))


def trace_pixels(mi, scene, camera: CameraModel, world_from_cam: np.ndarray, pixel_index: np.ndarray, seed: int,
                 spp: int, sampler: str) -> np.ndarray:  # fmt: skip
    """(n,) float32 box-filtered radiance of the pixels with flat indices `pixel_index` (n,) uint32
    (index = row * width + column, Mitsuba pixel [col, col+1) x [row, row+1)).

    Sample positions: `spp` (a power of two) per pixel on a jittered Hammersley set, digit-scrambled per
    pixel (a (0, m, 2)-net: stratified along x, y and every elementary interval, so edge estimates converge
    ~1/spp like multijitter), from a counter-based hash of (seed, pixel, sample): nothing depends on where
    the pixel sits in the wavefront. sampler: "net" or "independent" (uniform jitter). One lane per sample,
    summed per pixel in a fixed order on the host (no atomics), so the result is bitwise reproducible.

    Rays leave the world origin (Scenes.aim puts the station there) in the direction world_from_cam (3, 3) @
    (x, -c, z) of the sample's ideal pixel: the camera model removes lens distortion from each sample position,
    so the image is distorted exactly as the model says.
    """
    import drjit as dr

    bits = spp.bit_length() - 1
    u32, i32, f64 = mi.UInt32, mi.Int32, mi.Float64
    dist = camera.has_distortion
    pitch = camera.pixel_pitch_mm
    to_unit = 1.0 / 16777216.0  # 24 random bits -> [0, 1)
    # Rays are made here (ray_directions), not by Mitsuba's float32 perspective sensor, which shrank the image
    # by 1.2e-7 (0.0007 px at 5700 px from the centre of a P-31 frame). Sample positions are float64.
    a0 = math.floor(camera.cx_px + 0.5)
    b0 = math.floor(camera.cy_px + 0.5)
    a1, b1 = camera.cx_px + 0.5 - a0, camera.cy_px + 0.5 - b0
    origin = mi.Point3f(0.0, 0.0, 0.0)  # the station: aim() put the world origin there
    out = np.zeros(len(pixel_index), dtype=np.float64)
    per_launch = max(1, CHUNK_SAMPLES // spp)
    # One lane per (pixel, sample), the sample number j a lane variable: one compiled kernel per launch
    # whatever spp is (with j a Python constant, 1024 spp meant 128 kernels of a few thousand lanes each,
    # 100x slower). Lane sums are taken in float64 in a fixed order, so the result is bitwise reproducible.
    for s0 in range(0, len(pixel_index), per_launch):
        chunk = np.ascontiguousarray(pixel_index[s0 : s0 + per_launch], dtype=np.uint32)
        lane = dr.arange(u32, len(chunk) * spp)
        j = lane & (spp - 1)
        p = dr.gather(u32, u32(padded_for_jit(chunk)), lane >> bits)
        key = _pcg(p ^ _pcg(u32(seed)))
        col = p % camera.width_px
        row = p // camera.width_px
        h1 = _pcg(key + j)
        h2 = _pcg(h1 ^ u32(0x1B56C4E9))
        # 24-bit integers times 2^-24: exact in float64
        jx, jy = f64(h1 >> 8) * to_unit, f64(h2 >> 8) * to_unit
        if sampler == "net":
            scr_x = _pcg(key ^ u32(0x68E31DA4)) & (spp - 1)
            scr_y = _pcg(key ^ u32(0xB5297A4D)) & (spp - 1)
            sx = (f64(scr_x ^ j) + jx) / spp
            sy = (f64(scr_y ^ _bit_reverse(j, bits)) + jy) / spp
        else:  # independent
            sx, sy = jx, jy
        # the sample's offset from the principal point in pixels, image (distorted) coordinates, z up
        x_px = f64(i32(col) - a0) + (sx - a1)
        z_px = f64(b0 - i32(row)) + (b1 - sy)
        if dist:
            x_mm, z_mm = undistort_film_mm(x_px * pitch, z_px * pitch, camera)
            x_px, z_px = x_mm / pitch, z_mm / pitch
        ray = mi.Ray3f(origin, ray_directions(mi, world_from_cam, camera.c_px, x_px, z_px))
        # What the path integrator with max_depth 1 computes, without its unused machinery: the
        # radiance of the first surface hit (only emitters are bright; nothing is lit).
        si = scene.ray_intersect(ray)
        value = mi.luminance(si.emitter(scene).eval(si, si.is_valid()))
        dr.eval(value)
        out[s0 : s0 + len(chunk)] = value.numpy().astype(np.float64).reshape(len(chunk), spp).sum(axis=1)
    return (out / spp).astype(np.float32)


def near_radiance_change(image: np.ndarray, reach_px: int = 2) -> np.ndarray:
    """(H, W) bool: pixels within `reach_px` (Chebyshev) of a pixel of another value in `image` (H, W)."""
    from scipy.ndimage import maximum_filter, minimum_filter

    size = 2 * reach_px + 1
    return maximum_filter(image, size=size, mode="nearest") != minimum_filter(image, size=size, mode="nearest")


def window_pixels(film: CameraModel, windows) -> np.ndarray | None:
    """Sorted flat pixel indices (n,) uint32 covered by ROI windows (x0, y0, w, h, target_id); None for None."""
    if windows is None:
        return None
    mask = np.zeros((film.height_px, film.width_px), dtype=bool)
    for x0, y0, w, h, _tid in windows:
        mask[y0 : y0 + h, x0 : x0 + w] = True
    return np.flatnonzero(mask).astype(np.uint32)
