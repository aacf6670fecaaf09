"""Analytic test images of target plates with known centres. Pure numpy, no I/O, no Mitsuba.

Why a second image source beside the render stage: the detector's tests and benchmark need images whose
target centres are known exactly and which are cheap enough for CI, and they must not share the renderer's
code paths (a bug in both would cancel). Each plate is drawn through a known homography `image_from_plate`
(3, 3) that maps plate coordinates (a along +X, b along +Z, metres from the disc centre, homogeneous) to OpenCV
pixels (u right, v down, centres at integers). The disc centre's true image is `image_from_plate @ (0, 0, 1)`.

Pixel values are pixel-area integrals of the plate's radiance (white 1.0, black and background 0.0, as
scenes/three_plane.yaml), computed by supersampling: a coarse pass (4 x 4 samples) finds the pixels an edge
crosses and those are resampled on a fine regular grid (disc edge: default 32 x 32, area error below 1e-3 of a
pixel per edge pixel; marker edges 8 x 8, enough to decode; disc-rim pixels are chosen geometrically, so thin
slivers are not missed; the fit on unblurred images is within 2e-4 px of the true centre, docs/detect.md). Blur
and noise are then applied as the render stage's sensor model does (Gaussian blur of the linear image, then noise).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..testfield.plates import PlateLayout, marker_texture


@dataclass(frozen=True)
class PlateInstance:
    """One plate to draw: its marker id and the homography (3, 3) from plate metres to image pixels."""

    marker_id: int
    image_from_plate: np.ndarray

    @property
    def centre_px(self) -> np.ndarray:
        """(2,) the true image (u, v) of the disc centre (the target point)."""
        h = self.image_from_plate @ np.array([0.0, 0.0, 1.0])
        return h[:2] / h[2]


def fronto_parallel(centre_px: tuple[float, float], px_per_m: float) -> np.ndarray:
    """(3, 3) image_from_plate of a plate parallel to the image plane: +a right, +b up (v down)."""
    u0, v0 = centre_px
    return np.array([[px_per_m, 0.0, u0], [0.0, -px_per_m, v0], [0.0, 0.0, 1.0]])


def tilted(
    centre_px: tuple[float, float],
    px_per_m: float,
    principal_distance_px: float,
    tilt_deg: float,
    axis: str = "vertical",
) -> np.ndarray:
    """(3, 3) image_from_plate of a plate rotated by `tilt_deg` about its vertical (b) or horizontal (a) axis
    through the disc centre, seen by a pinhole camera of principal distance `principal_distance_px` whose
    principal point is at the image of the disc centre minus nothing (the centre is on the optical axis when
    centre_px is the principal point; elsewhere this is the same camera shifted, which keeps the geometry
    exact). Scale: `px_per_m` at the disc centre before tilting (distance = c_px / px_per_m)."""
    t = np.radians(tilt_deg)
    dist_m = principal_distance_px / px_per_m
    if axis == "vertical":  # plate a axis turns towards the camera's depth axis
        r1 = np.array([np.cos(t), 0.0, np.sin(t)])
        r2 = np.array([0.0, 1.0, 0.0])
    elif axis == "horizontal":
        r1 = np.array([1.0, 0.0, 0.0])
        r2 = np.array([0.0, np.cos(t), np.sin(t)])
    else:
        raise ValueError(f"axis: expected 'vertical' or 'horizontal', found {axis!r}")
    # camera frame: x right, y up, z = depth away from the camera; plate point p = a r1 + b r2 + (0, 0, D)
    k = np.array([[principal_distance_px, 0.0, centre_px[0]], [0.0, -principal_distance_px, centre_px[1]], [0, 0, 1]])
    return k @ np.column_stack([r1, r2, [0.0, 0.0, dist_m]])


def plate_radiance(layout: PlateLayout, texture: np.ndarray, a_m: np.ndarray, b_m: np.ndarray) -> np.ndarray:
    """Radiance (same shape as a_m) of one plate at plate coordinates (a, b) in metres: the white disc,
    the marker texture inside its quiet-zone square, black elsewhere (backing and background are both 0)."""
    out = (a_m * a_m + b_m * b_m <= layout.disc_radius_m**2).astype(np.float64)
    t = texture.shape[0]
    col = np.floor((a_m - layout.quiet_min_m[0]) / layout.module_m).astype(np.int64)
    row = np.floor((layout.quiet_max_m[1] - b_m) / layout.module_m).astype(np.int64)
    inside = (col >= 0) & (col < t) & (row >= 0) & (row < t)
    out[inside] = texture[row[inside], col[inside]]
    return out


def _sample(plate_from_image: np.ndarray, layout, texture, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    p = plate_from_image
    w = p[2, 0] * u + p[2, 1] * v + p[2, 2]
    a = (p[0, 0] * u + p[0, 1] * v + p[0, 2]) / w
    b = (p[1, 0] * u + p[1, 1] * v + p[1, 2]) / w
    return plate_radiance(layout, texture, a, b)


def _pixel_means(plate_from_image, layout, texture, us: np.ndarray, vs: np.ndarray, n: int) -> np.ndarray:
    """Mean of an n x n regular grid of samples over each pixel (us, vs: (K,) pixel centres)."""
    off = (np.arange(n) + 0.5) / n - 0.5
    du, dv = np.meshgrid(off, off, indexing="xy")
    out = np.empty(len(us))
    chunk = max(1, 2_000_000 // (n * n))
    for s in range(0, len(us), chunk):
        uu = us[s : s + chunk, None] + du.ravel()[None]
        vv = vs[s : s + chunk, None] + dv.ravel()[None]
        out[s : s + chunk] = _sample(plate_from_image, layout, texture, uu, vv).mean(axis=1)
    return out


def draw_plate(image: np.ndarray, layout: PlateLayout, plate: PlateInstance, fine: int = 32, coarse: int = 4) -> None:
    """Add one plate's pixel-area-integrated radiance to `image` (H, W) float64 in place.

    Only the plate's bounding box is touched; plates must not overlap (as on the test object), except when
    used deliberately to occlude: later plates replace earlier ones inside their own backing rectangle.
    """
    h_px, w_px = image.shape
    hmat = np.asarray(plate.image_from_plate, dtype=float)
    corners = np.array(
        [[layout.plate_min_m[0], layout.plate_min_m[1]], [layout.plate_max_m[0], layout.plate_min_m[1]],
         [layout.plate_max_m[0], layout.plate_max_m[1]], [layout.plate_min_m[0], layout.plate_max_m[1]]]
    )  # fmt: skip
    hc = np.column_stack([corners, np.ones(4)]) @ hmat.T
    uv = hc[:, :2] / hc[:, 2:]
    u0, v0 = np.maximum(np.floor(uv.min(axis=0)).astype(int) - 1, 0)
    u1, v1 = np.minimum(np.ceil(uv.max(axis=0)).astype(int) + 1, [w_px - 1, h_px - 1])
    if u1 < u0 or v1 < v0:
        return
    vv, uu = np.mgrid[v0 : v1 + 1, u0 : u1 + 1]
    us, vs = uu.ravel().astype(float), vv.ravel().astype(float)
    plate_from_image = np.linalg.inv(hmat)
    texture = marker_texture(layout, plate.marker_id).astype(np.float64)
    # coarse pass; pixels whose coarse samples disagree (or whose neighbours' do) hold an edge
    means = _pixel_means(plate_from_image, layout, texture, us, vs, coarse)
    grid = means.reshape(vv.shape)
    edge = (grid > 0) & (grid < 1)
    from scipy.ndimage import binary_dilation

    edge = binary_dilation(edge, iterations=1).ravel()
    a_b = np.column_stack([us, vs, np.ones_like(us)]) @ plate_from_image.T
    a_m, b_m = a_b[:, 0] / a_b[:, 2], a_b[:, 1] / a_b[:, 2]
    # the disc edge carries the measurement and gets the fine grid. Which pixels it crosses is decided by
    # geometry, not by the coarse samples: a rim that clips a pixel in a thin sliver between two sample rows
    # leaves every coarse sample equal (that missed 0.08-px slivers and cost 0.003 px in the centre)
    corner_r = []
    for du, dv in ((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)):
        c_ab = np.column_stack([us + du, vs + dv, np.ones_like(us)]) @ plate_from_image.T
        corner_r.append(np.hypot(c_ab[:, 0] / c_ab[:, 2], c_ab[:, 1] / c_ab[:, 2]))
    corner_r = np.array(corner_r)
    half_diag = 0.5 * (corner_r.max(axis=0) - corner_r.min(axis=0)) + 1e-12  # pixel size in plate metres
    rim = (corner_r.min(axis=0) - half_diag <= layout.disc_radius_m) & (corner_r.max(axis=0) >= layout.disc_radius_m)
    rim |= np.abs(np.hypot(a_m, b_m) - layout.disc_radius_m) <= 2 * half_diag
    if rim.any():
        means[rim] = _pixel_means(plate_from_image, layout, texture, us[rim], vs[rim], fine)
    sel = edge & ~rim
    if sel.any():
        means[sel] = _pixel_means(plate_from_image, layout, texture, us[sel], vs[sel], min(fine, 8))
    # the plate's backing rectangle replaces what was there (an occluding plate hides what lies behind it)
    inside = (
        (a_m >= layout.plate_min_m[0]) & (a_m <= layout.plate_max_m[0])
        & (b_m >= layout.plate_min_m[1]) & (b_m <= layout.plate_max_m[1])
    )  # fmt: skip
    sub = image[v0 : v1 + 1, u0 : u1 + 1].ravel()
    # outside the backing keep the old value; inside take the new one; pixels the backing edge crosses add
    # (the backing is black, so an edge pixel of it is the old content times the uncovered fraction: ignored
    # here because the backing only meets black background on the test object)
    sub = np.where(inside, means, np.maximum(sub, means))
    image[v0 : v1 + 1, u0 : u1 + 1] = sub.reshape(vv.shape)


def synthetic_image(
    shape: tuple[int, int],
    layout: PlateLayout,
    plates: list[PlateInstance],
    blur_sigma_px: float = 0.0,
    noise_sigma: float = 0.0,
    rng: np.random.Generator | None = None,
    fine: int = 32,
) -> np.ndarray:
    """(H, W) float32 linear image of the plates (white 1.0 on black 0.0), blurred by a Gaussian of
    `blur_sigma_px` and with additive Gaussian noise of standard deviation `noise_sigma` (radiance units)."""
    image = np.zeros(shape, dtype=np.float64)
    for p in plates:
        draw_plate(image, layout, p, fine=fine)
    if blur_sigma_px > 0:
        from scipy.ndimage import gaussian_filter

        image = gaussian_filter(image, blur_sigma_px, mode="nearest", truncate=4.0)
    if noise_sigma > 0:
        rng = rng if rng is not None else np.random.default_rng(0)
        image = image + rng.normal(0.0, noise_sigma, size=image.shape)
    return image.astype(np.float32)


_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(16)


def _column_coverage(cx: float, cy: float, r: float, i: int, j: int) -> float:
    """Exact area of the unit pixel centred at (i, j) inside the circle (centre (cx, cy), radius r): the covered
    height of each column x is smooth between the kinks where the circle meets the pixel's rows or ends, so a
    16-point Gauss-Legendre rule between consecutive kinks integrates it to rounding."""
    x0, x1, y0, y1 = i - 0.5, i + 0.5, j - 0.5, j + 0.5
    kinks = [x0, x1, cx - r, cx + r]
    for y in (y0, y1):
        h2 = r * r - (y - cy) ** 2
        if h2 > 0:
            kinks += [cx - np.sqrt(h2), cx + np.sqrt(h2)]
    kinks = sorted(k for k in kinks if x0 <= k <= x1)
    area = 0.0
    for a, b in zip(kinks[:-1], kinks[1:]):
        if b > a:
            x = 0.5 * (b - a) * _GL_NODES + 0.5 * (a + b)
            h = np.sqrt(np.clip(r * r - (x - cx) ** 2, 0.0, None))
            cover = np.clip(np.minimum(cy + h, y1) - np.maximum(cy - h, y0), 0.0, None)
            area += 0.5 * (b - a) * float(_GL_WEIGHTS @ cover)
    return area


def exact_disc_image(shape: tuple[int, int], centre_px: tuple[float, float], radius_px: float) -> np.ndarray:
    """(H, W) float64 image of one white disc (1.0) on black (0.0), each pixel its exact covered area (to ~1e-15;
    pixel centres at integers). Slower than `draw_plate` (a Python loop over the ~2 pi r rim pixels) but free of
    its supersampling error (1e-3 of a pixel per edge pixel), which is what a test of the fit model at 1e-6 px
    needs."""
    h, w = shape
    jj, ii = np.mgrid[0:h, 0:w]
    dist = np.hypot(ii - centre_px[0], jj - centre_px[1]) - radius_px
    image = (dist < 0).astype(np.float64)
    for j, i in np.argwhere(np.abs(dist) <= 0.75):  # a pixel's corners lie within sqrt(2) / 2 of its centre
        image[j, i] = _column_coverage(centre_px[0], centre_px[1], radius_px, int(i), int(j))
    return image


def grid_of_plates(
    layout: PlateLayout,
    ids: list[int],
    px_per_m: float,
    columns: int,
    rng: np.random.Generator,
    spacing_m: tuple[float, float] | None = None,
    origin_px: tuple[float, float] = (0.0, 0.0),
) -> tuple[tuple[int, int], list[PlateInstance]]:
    """Fronto-parallel plates on a grid with random sub-pixel centre offsets (uniform in [0, 1) px).

    Returns the image shape (H, W) that holds them with a margin, and the plates."""
    size = layout.plate_max_m - layout.plate_min_m
    step = np.asarray(spacing_m) if spacing_m is not None else size * np.array([1.15, 1.3])
    rows = int(np.ceil(len(ids) / columns))
    margin_px = 0.25 * size[1] * px_per_m + 4
    plates = []
    for k, i in enumerate(ids):
        r, c = divmod(k, columns)
        u = origin_px[0] + margin_px + (c * step[0] - layout.plate_min_m[0]) * px_per_m + rng.uniform()
        v = origin_px[1] + margin_px + (r * step[1] + layout.plate_max_m[1]) * px_per_m + rng.uniform()
        plates.append(PlateInstance(int(i), fronto_parallel((u, v), px_per_m)))
    w = int(np.ceil(2 * margin_px + (columns - 1) * step[0] * px_per_m + size[0] * px_per_m)) + 2
    h = int(np.ceil(2 * margin_px + (rows - 1) * step[1] * px_per_m + size[1] * px_per_m)) + 2
    return (h, w), plates


def exposure_plates(exposure, points_m: np.ndarray, depth_order: bool = True) -> list[PlateInstance]:
    """The plates of targets at `points_m` (N, 3) (plates in planes Y = const facing +Y, a along +X, b along +Z)
    as seen by `exposure` (camera.exposure.Exposure; its camera's pinhole part, distortion left out): exact
    homographies, so rotated stations get true perspective. Ordered
    farthest first (when depth_order) so that nearer plates drawn later occlude farther ones; marker id = index.

    With camera coordinates p_c = R (P - C) and w = -y_c: u w = f x_c - cx y_c, v w = -f z_c - cy y_c
    (f = c / pitch), the collinearity equations in OpenCV pixels."""
    r = exposure.cam_from_object
    cam = exposure.camera
    f = cam.c_px
    a = np.array([[f, -cam.cx_px, 0.0], [0.0, -cam.cy_px, -f], [0.0, -1.0, 0.0]])
    e_x, e_z = r @ np.array([1.0, 0.0, 0.0]), r @ np.array([0.0, 0.0, 1.0])
    plates, depth = [], []
    for i, p in enumerate(np.asarray(points_m, dtype=float)):
        t = r @ (p - exposure.position_m)
        plates.append(PlateInstance(i, a @ np.column_stack([e_x, e_z, t])))
        depth.append(-t[1])
    if depth_order:
        plates = [plates[k] for k in np.argsort(depth)[::-1]]
    return plates
