"""Interior orientation of a digital camera: collinearity, Brown–Conrady distortion, affinity and the pixel grid.

Film coordinates (x, z) are in mm from the principal point, x right and z up (along the camera frame's x_c and
z_c, see frames.py). "Ideal" film coordinates are the pinhole projection; "image" film coordinates include lens
distortion and affinity, i.e. where the point really lands on the sensor. Pixels follow OpenCV: pixel centres at
integer (u, v), u right, v down.

`distort_film_mm` / `undistort_film_mm` use only + - * / on their inputs so that the same code runs on numpy
arrays, Python floats and the Dr.Jit arrays of the ray tracer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.errors import PipelineError

_COEFFS = ("k1", "k2", "k3", "p1", "p2", "b1", "b2")


class CameraError(PipelineError):
    """A camera model that cannot be built, or input of the wrong shape or kind."""


def _affinity(coeffs) -> tuple[float, float]:
    # The config's Distortion has no affinity terms; treat them as zero there.
    return getattr(coeffs, "b1", 0.0), getattr(coeffs, "b2", 0.0)


def _brown(x, z, k):
    r2 = x * x + z * z
    radial = 1.0 + r2 * (k.k1 + r2 * (k.k2 + r2 * k.k3))
    xd = x * radial + 2.0 * k.p1 * x * z + k.p2 * (r2 + 2.0 * x * x)
    zd = z * radial + k.p1 * (r2 + 2.0 * z * z) + 2.0 * k.p2 * x * z
    return xd, zd


def _brown_jacobian(x, z, k):
    """d(xd, zd)/d(x, z) of `_brown` as (dxd_dx, dxd_dz, dzd_dx, dzd_dz); the off-diagonal terms are equal."""
    r2 = x * x + z * z
    radial = 1.0 + r2 * (k.k1 + r2 * (k.k2 + r2 * k.k3))
    g = k.k1 + r2 * (2.0 * k.k2 + 3.0 * r2 * k.k3)  # d radial / d r2
    cross = 2.0 * x * z * g + 2.0 * k.p1 * x + 2.0 * k.p2 * z
    dxx = radial + 2.0 * x * x * g + 2.0 * k.p1 * z + 6.0 * k.p2 * x
    dzz = radial + 2.0 * z * z * g + 6.0 * k.p1 * z + 2.0 * k.p2 * x
    return dxx, cross, cross, dzz


def distort_film_mm(x, z, coeffs):
    """Ideal (pinhole) film coordinates -> image film coordinates, both in mm from the principal point.

    x, z: arrays of any type supporting + - * / (numpy, Dr.Jit, float). coeffs: any object with attributes k1 k2 k3
    p1 p2 (mm^-2, mm^-4, mm^-6, mm^-1, mm^-1) and optionally b1 b2 (dimensionless affinity, default 0).
    """
    xd, zd = _brown(x, z, coeffs)
    b1, b2 = _affinity(coeffs)
    if b1 != 0.0 or b2 != 0.0:
        xd = xd + b1 * xd + b2 * zd
    return xd, zd


def undistort_film_mm(xd, zd, coeffs, iterations: int = 8):
    """Inverse of `distort_film_mm`: image film coordinates (mm) -> ideal film coordinates (mm).

    The affinity is inverted in closed form, the Brown–Conrady part by `iterations` Newton steps with the analytic
    Jacobian, starting from the distorted point. Newton rather than the usual fixed-point iteration because the
    latter converges only linearly (rate ~ 3 k1 r^2), too slowly for strong distortion at the format corners.
    A fixed count and no convergence test keeps it branch-free for Dr.Jit.
    """
    b1, b2 = _affinity(coeffs)
    if b1 != 0.0 or b2 != 0.0:
        xd = (xd - b2 * zd) / (1.0 + b1)
    x, z = xd, zd
    for _ in range(iterations):
        fx, fz = _brown(x, z, coeffs)
        ex, ez = fx - xd, fz - zd
        a, b, c, d = _brown_jacobian(x, z, coeffs)
        det = a * d - b * c
        x, z = x - (d * ex - b * ez) / det, z - (a * ez - c * ex) / det
    return x, z


def _points(a, k: int, what: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != k:
        raise CameraError(
            f"{what}: expected an (N, {k}) array, found shape {arr.shape}; fix: pass np.atleast_2d(points) or "
            f"reshape to (-1, {k})"
        )
    return arr


def _finite(value, what: str, fix: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not math.isfinite(v):
        raise CameraError(f"{what}: expected a finite number, found {value!r}; fix: {fix}")
    return v


@dataclass(frozen=True)
class CameraModel:
    """Interior orientation: principal distance, pixel grid, principal point offset, distortion and affinity.

    principal_point_mm = (ppx, ppz) is the offset of the principal point from the image centre, x right, z up.
    k1 k2 k3 (mm^-2, mm^-4, mm^-6), p1 p2 (mm^-1): Brown–Conrady on film mm; b1 b2: affinity on x (Fraser).
    """

    principal_distance_mm: float
    pixel_pitch_mm: float
    width_px: int
    height_px: int
    principal_point_mm: tuple[float, float] = (0.0, 0.0)
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    b1: float = 0.0
    b2: float = 0.0
    name: str = ""

    def __post_init__(self) -> None:
        who = f"camera {self.name!r}"
        for attr in ("principal_distance_mm", "pixel_pitch_mm"):
            v = _finite(getattr(self, attr), f"{who}: {attr}", f"give {attr} as a positive number")
            if v <= 0:
                raise CameraError(f"{who}: expected {attr} > 0, found {v}; fix: give a positive {attr}")
            object.__setattr__(self, attr, v)
        for attr in ("width_px", "height_px"):
            v = getattr(self, attr)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise CameraError(f"{who}: expected {attr} an integer >= 1, found {v!r}; fix: give a whole pixel count")
            object.__setattr__(self, attr, int(v))
        pp = tuple(self.principal_point_mm) if np.ndim(self.principal_point_mm) == 1 else ()
        if len(pp) != 2:
            raise CameraError(
                f"{who}: expected principal_point_mm = (ppx, ppz), found {self.principal_point_mm!r}; "
                "fix: give two numbers in mm"
            )
        pp = tuple(_finite(v, f"{who}: principal_point_mm", "give finite offsets in mm") for v in pp)
        object.__setattr__(self, "principal_point_mm", pp)
        for attr in _COEFFS:
            v = _finite(getattr(self, attr), f"{who}: {attr}", f"give {attr} as a finite number (0 for none)")
            object.__setattr__(self, attr, v)
        if self.b1 <= -1.0:
            raise CameraError(
                f"{who}: expected b1 > -1 (x scale 1 + b1 > 0), found {self.b1}; fix: check b1's sign/units"
            )

    # ---- construction ------------------------------------------------------------------------------------------

    @classmethod
    def of(cls, camera, coverage_mm: tuple[float, float] | None = None) -> CameraModel:
        """The model of a camera description with attributes name, principal_distance_mm, format_mm (w, h),
        pixel_pitch_um, principal_point_mm and distortion (k1 k2 k3 p1 p2, optionally b1 b2), imaged over
        `coverage_mm` (w, h) centred on the format centre (default: the whole format)."""
        w_mm, h_mm = coverage_mm if coverage_mm is not None else camera.format_mm
        pitch_mm = camera.pixel_pitch_um * 1e-3
        w_px, h_px = int(round(w_mm / pitch_mm)), int(round(h_mm / pitch_mm))
        if min(w_px, h_px) < 1:
            raise CameraError(
                f"camera {camera.name}: expected an image of at least 1 x 1 pixel, found {w_mm} x {h_mm} mm at "
                f"{camera.pixel_pitch_um} um; fix: use a smaller pixel_pitch_um or a larger coverage"
            )
        dist = camera.distortion
        return cls(
            principal_distance_mm=camera.principal_distance_mm,
            pixel_pitch_mm=pitch_mm,
            width_px=w_px,
            height_px=h_px,
            principal_point_mm=tuple(camera.principal_point_mm),
            **{k: getattr(dist, k, 0.0) for k in _COEFFS},
            name=camera.name,
        )

    @classmethod
    def from_opencv(cls, K, dist, width_px: int, height_px: int, pixel_pitch_mm: float, name: str = "") -> CameraModel:
        """Inverse of `to_opencv`. K: (3, 3); dist: 4, 5, 8, 12 or 14 OpenCV coefficients (k1 k2 p1 p2 [k3 ...]),
        of which only the first five may be nonzero."""
        who = f"camera {name!r}"
        K = np.asarray(K, dtype=float)
        if K.shape != (3, 3) or K[1, 0] != 0 or np.any(K[2] != (0.0, 0.0, 1.0)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CameraError(
                f"{who}: expected an OpenCV camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, "
                f"found {K.tolist()}; fix: pass the 3 x 3 intrinsic matrix from calibrateCamera"
            )
        if K[0, 1] != 0:
            raise CameraError(
                f"{who}: expected zero skew K[0, 1], found {K[0, 1]}; fix: calibrate without skew (OpenCV's "
                "projectPoints and undistortPoints ignore it anyway)"
            )
        d = np.zeros(5) if dist is None else np.asarray(dist, dtype=float).ravel()
        if d.size not in (0, 4, 5, 8, 12, 14):
            raise CameraError(
                f"{who}: expected 4, 5, 8, 12 or 14 distortion coefficients, found {d.size}; fix: pass k1 k2 p1 p2 k3"
            )
        if np.any(d[5:] != 0):
            raise CameraError(
                f"{who}: expected only k1 k2 p1 p2 k3 nonzero, found {d[5:].tolist()} beyond them (rational, "
                "thin-prism or tilt terms are not represented); fix: calibrate with the 5-coefficient model"
            )
        k1_cv, k2_cv, p1_cv, p2_cv, k3_cv = np.concatenate([d[:5], np.zeros(5 - min(d.size, 5))])
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        c = fy * pixel_pitch_mm
        # film x = c x_n, film z = -c y_n, r2_mm = c^2 r2_n: see to_opencv.
        return cls(
            principal_distance_mm=c,
            pixel_pitch_mm=pixel_pitch_mm,
            width_px=width_px,
            height_px=height_px,
            principal_point_mm=(
                (cx - (width_px - 1) / 2) * pixel_pitch_mm,
                ((height_px - 1) / 2 - cy) * pixel_pitch_mm,
            ),
            k1=k1_cv / c**2,
            k2=k2_cv / c**4,
            k3=k3_cv / c**6,
            p1=-p1_cv / c,
            p2=p2_cv / c,
            b1=fx / fy - 1.0,
            name=name,
        )

    def to_opencv(self) -> tuple[np.ndarray, np.ndarray]:
        """(K (3, 3), dist (5,) = k1 k2 p1 p2 k3) in OpenCV's normalised-coordinate convention.

        With x_n = x_c' / z_c' of OpenCV's frame: film x = c x_n and film z = -c y_n, so k1_cv = k1 c^2, k2_cv = k2 c^4,
        k3_cv = k3 c^6, p1_cv = -p1 c, p2_cv = p2 c; b1 goes into fx = c_px (1 + b1).
        """
        if self.b2 != 0:
            raise CameraError(
                f"camera {self.name!r}: expected b2 = 0 for OpenCV, found b2 = {self.b2}; OpenCV would need it as the "
                "skew K[0, 1] = -c_px b2, which projectPoints and undistortPoints ignore; fix: use CameraModel's own "
                "mappings, or re-estimate the camera without b2"
            )
        c = self.principal_distance_mm
        K = self.k_matrix
        K[0, 0] *= 1.0 + self.b1
        dist = np.array([self.k1 * c**2, self.k2 * c**4, -self.p1 * c, self.p2 * c, self.k3 * c**6])
        return K, dist

    # ---- derived quantities --------------------------------------------------------------------------------------

    @property
    def c_px(self) -> float:
        return self.principal_distance_mm / self.pixel_pitch_mm

    @property
    def cx_px(self) -> float:
        return (self.width_px - 1) / 2 + self.principal_point_mm[0] / self.pixel_pitch_mm

    @property
    def cy_px(self) -> float:
        return (self.height_px - 1) / 2 - self.principal_point_mm[1] / self.pixel_pitch_mm

    @property
    def format_mm(self) -> tuple[float, float]:
        return self.width_px * self.pixel_pitch_mm, self.height_px * self.pixel_pitch_mm

    @property
    def has_distortion(self) -> bool:
        return any(getattr(self, k) != 0 for k in _COEFFS)

    @property
    def k_matrix(self) -> np.ndarray:
        """(3, 3) OpenCV camera matrix of the pinhole part (fx = fy = c_px, no affinity)."""
        return np.array([[self.c_px, 0.0, self.cx_px], [0.0, self.c_px, self.cy_px], [0.0, 0.0, 1.0]])

    # ---- mappings ----------------------------------------------------------------------------------------------

    def pixel_from_film(self, film_mm) -> np.ndarray:
        """(N, 2) image film (x_mm, z_mm), distortion included -> (N, 2) pixel (u_px, v_px)."""
        f = _points(film_mm, 2, "pixel_from_film")
        p = self.pixel_pitch_mm
        return np.column_stack([self.cx_px + f[:, 0] / p, self.cy_px - f[:, 1] / p])

    def film_from_pixel(self, uv_px) -> np.ndarray:
        """(N, 2) pixel (u_px, v_px) -> (N, 2) image film (x_mm, z_mm), still distorted."""
        uv = _points(uv_px, 2, "film_from_pixel")
        p = self.pixel_pitch_mm
        return np.column_stack([(uv[:, 0] - self.cx_px) * p, (self.cy_px - uv[:, 1]) * p])

    def distort(self, film_ideal_mm) -> np.ndarray:
        """(N, 2) ideal film mm -> (N, 2) image film mm (distortion and affinity)."""
        f = _points(film_ideal_mm, 2, "distort")
        return np.column_stack(distort_film_mm(f[:, 0], f[:, 1], self))

    def undistort(self, film_mm) -> np.ndarray:
        """(N, 2) image film mm -> (N, 2) ideal film mm."""
        f = _points(film_mm, 2, "undistort")
        return np.column_stack(undistort_film_mm(f[:, 0], f[:, 1], self))

    def pixel_from_ideal(self, film_ideal_mm) -> np.ndarray:
        """(N, 2) ideal film mm -> (N, 2) pixel where the point is imaged."""
        return self.pixel_from_film(self.distort(film_ideal_mm))

    def ideal_from_pixel(self, uv_px) -> np.ndarray:
        """(N, 2) pixel -> (N, 2) ideal film mm."""
        return self.undistort(self.film_from_pixel(uv_px))

    def ideal_pixel_from_pixel(self, uv_px) -> np.ndarray:
        """(N, 2) pixel -> (N, 2) ideal pixel (cx + x_ideal / pitch, cy - z_ideal / pitch), the pinhole image."""
        return self.pixel_from_film(self.ideal_from_pixel(uv_px))

    def pixel_from_ideal_pixel(self, uv_ideal_px) -> np.ndarray:
        """(N, 2) ideal pixel -> (N, 2) pixel; inverse of `ideal_pixel_from_pixel`."""
        return self.pixel_from_ideal(self.film_from_pixel(uv_ideal_px))

    def film_from_camera(self, points_cam) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) camera-frame points (any length unit) -> (ideal film mm (N, 2), depth (N,) = -y_c, same unit).

        Points behind the camera (depth <= 0) get a meaningless film position; mask them with depth.
        """
        pc = _points(points_cam, 3, "film_from_camera")
        depth = -pc[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            film = self.principal_distance_mm * pc[:, [0, 2]] / depth[:, None]
        return film, depth

    def camera_from_film(self, film_ideal_mm) -> np.ndarray:
        """(N, 2) ideal film mm -> (N, 3) camera-frame ray directions (x, -c, z) in mm, not normalised."""
        f = _points(film_ideal_mm, 2, "camera_from_film")
        return np.column_stack([f[:, 0], np.full(len(f), -self.principal_distance_mm), f[:, 1]])

    def project(self, points_m, cam_from_object, position_m) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) object points (m) seen from a camera at position_m (3,) with rotation cam_from_object (3, 3)
        -> (uv_px (N, 2) with distortion, depth_m (N,) along the optical axis; <= 0 behind the camera)."""
        film, depth = self.film_from_camera(_to_camera(points_m, cam_from_object, position_m))
        return self.pixel_from_ideal(film), depth

    # ---- Jacobians ---------------------------------------------------------------------------------------------

    def distortion_jacobian(self, film_ideal_mm) -> np.ndarray:
        """(N, 2) ideal film mm -> (N, 2, 2) d(image film x, z)/d(ideal film x, z), affinity included."""
        f = _points(film_ideal_mm, 2, "distortion_jacobian")
        a, b, c, d = _brown_jacobian(f[:, 0], f[:, 1], self)
        jac = np.stack([np.stack([a, b], -1), np.stack([c, d], -1)], -2)
        affinity = np.array([[1.0 + self.b1, self.b2], [0.0, 1.0]])
        return affinity @ jac

    def ideal_pixel_jacobian(self, uv_px) -> np.ndarray:
        """(N, 2) pixel -> (N, 2, 2) d(ideal pixel u, v)/d(pixel u, v)."""
        inv = np.linalg.inv(self.distortion_jacobian(self.ideal_from_pixel(uv_px)))
        # Both pixel grids flip z into v with the same pitch: the scales cancel, the flips negate the cross terms.
        flip = np.array([1.0, -1.0])
        return inv * flip[:, None] * flip[None, :]

    def film_jacobian_mm_per_m(self, points_m, cam_from_object, position_m) -> np.ndarray:
        """(N, 3) object points (m) -> (N, 2, 3) d(ideal film x, z)/d(object X, Y, Z) in mm per m.

        Collinearity only: adjustments work in ideal film coordinates, so distortion is excluded.
        """
        pc = _to_camera(points_m, cam_from_object, position_m)
        xc, yc, zc = pc.T
        c = self.principal_distance_mm
        zero = np.zeros_like(xc)
        d_cam = np.stack(
            [np.stack([-c / yc, c * xc / yc**2, zero], -1), np.stack([zero, c * zc / yc**2, -c / yc], -1)], -2
        )
        return d_cam @ np.asarray(cam_from_object, dtype=float)


def _to_camera(points_m, cam_from_object, position_m) -> np.ndarray:
    """(N, 3) object points -> (N, 3) camera-frame points, same unit."""
    p = _points(points_m, 3, "project")
    r = np.asarray(cam_from_object, dtype=float)
    c = np.asarray(position_m, dtype=float)
    if r.shape != (3, 3) or c.shape != (3,):
        raise CameraError(
            f"project: expected cam_from_object (3, 3) and position_m (3,), found {r.shape} and {c.shape}; fix: pass "
            "frames.cam_from_object(rotation_deg) and the station position"
        )
    return (p - c) @ r.T


__all__ = ["CameraError", "CameraModel", "distort_film_mm", "undistort_film_mm"]
