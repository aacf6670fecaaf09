"""The Mitsuba scene of the test field and its frames (docs/render.md).

Frames, once (tested in tests/test_render_geometry.py):
- Object frame (paper): X along the base, Y depth towards the stations, Z up. With film x "right" this frame is
  left-handed, so the Mitsuba world is `WORLD_FROM_OBJECT = diag(1, -1, 1)` (right-handed: x right, y away
  from the stations, z up). The world is in millimetres (`WORLD_MM_PER_M`): the paper's coordinates are whole
  millimetres, exact in float32, where in metres a station at X = 11.4 m sat 0.38 um off.
- Camera (camera/frames.py): x_c along film x, y_c back towards the camera, z_c up. Mitsuba's camera looks along
  local +z with local +x to the image *left* and +y up, so mitsuba_to_world = WORLD_FROM_OBJECT @ [-r_x, r_z, -r_y]
  (columns), r_* the rows of cam_from_object.
- Pixels: OpenCV, centres at integers. Mitsuba pixel i covers [i, i+1): opencv = mitsuba - 0.5.

The plates are three meshes: a black backing, the markers, whose emitter radiance is one atlas texture (nearest
filter, one texel per module: sharp module edges at any image scale), and the white emitting discs, each a
1024-sided polygon of the circle's area (DISC_SIDES says why not an analytic disk).
"""

from __future__ import annotations

import math

import numpy as np

from ...camera.exposure import Exposure
from ...camera.frames import WORLD_FROM_OBJECT
from ...camera.model import CameraModel
from ...config import RenderConfig
from ...errors import ConfigError
from ...testfield.grid import TestObject
from ...testfield.plates import PlateLayout, marker_atlas, plate_points_m, rect_ab

WORLD_MM_PER_M = 1000.0  # Mitsuba world units per object metre
MITSUBA_TO_OPENCV_PX = -0.5  # add to a Mitsuba continuous pixel coordinate to get the OpenCV one
# Clip planes in world units (mm): 1 cm to 10 km, far enough for any sweep (Mitsuba's default 1e4 would clip).
NEAR_CLIP_MM, FAR_CLIP_MM = 10.0, 1.0e7
# Sides of the polygon that renders each disc. Why a polygon: an analytic Mitsuba disk is placed by its float32
# inverse transform, whose translation (the disc 10-15 m from the station, in radii) is rounded to 1e-5 radii;
# that moved each disc's image by a fixed 0.00007 px RMS (up to 0.00017 px) on a convergent 20 mm frame, 0.2 of
# the detector's bound. A polygon's vertices are rounded independently, so its centre is off by their rounding
# over sqrt(sides). 1024 sides depart from the circle by 4.7e-6 of its radius: 0.001 px at a 200-px radius.
DISC_SIDES = 1024


def mitsuba_to_world(cam_from_object: np.ndarray) -> np.ndarray:
    """(3, 3) rotation from Mitsuba's camera frame (x left, y up, z forward) to the Mitsuba world."""
    r = np.asarray(cam_from_object, dtype=float)
    cols = np.column_stack([-r[0], r[2], -r[1]])  # left = -x_c, up = z_c, forward = -y_c, in object axes
    m = WORLD_FROM_OBJECT @ cols
    if not np.allclose(m.T @ m, np.eye(3), atol=1e-9) or np.linalg.det(m) < 0:
        raise ConfigError(
            f"station rotation: expected a proper rotation, found det {np.linalg.det(m):.6f}; fix: check rotation_deg"
        )
    return m


def world_mm_from_object_m(points_m: np.ndarray) -> np.ndarray:
    """Mitsuba world points (..., 3) in mm from object points (..., 3) in metres."""
    return (np.asarray(points_m, dtype=float) @ WORLD_FROM_OBJECT.T) * WORLD_MM_PER_M


def sensor_fields(camera: CameraModel) -> dict:
    """Mitsuba perspective-sensor fields for the pinhole part of the camera (fov along x from the *sampled*
    width). Only the scalar fallback renders through this sensor; the JIT tracer makes its own rays."""
    w_mm, h_mm = camera.format_mm
    fov_deg = math.degrees(2 * math.atan(w_mm / 2 / camera.principal_distance_mm))
    # Mitsuba: a positive offset moves the principal point left (x) / up (y), in fractions of the film size.
    ppx_mm, ppz_mm = camera.principal_point_mm
    return {
        "fov": fov_deg,
        "fov_axis": "x",
        "principal_point_offset_x": -ppx_mm / w_mm,
        "principal_point_offset_y": ppz_mm / h_mm,
        "near_clip": NEAR_CLIP_MM,
        "far_clip": FAR_CLIP_MM,
    }


def mesh(mi, name: str, vertices_mm: np.ndarray, faces: np.ndarray, uv: np.ndarray | None, props):
    """A Mitsuba mesh of vertices (V, 3) in world mm, faces (F, 3) and optional texture coordinates (V, 2)."""
    out = mi.Mesh(name, len(vertices_mm), len(faces), props=props, has_vertex_normals=False,
                  has_vertex_texcoords=uv is not None)  # fmt: skip
    params = mi.traverse(out)

    # the buffers' own types: Dr.Jit arrays in JIT variants, dynamic scalar arrays in scalar_rgb
    def put(key: str, values: np.ndarray, dtype) -> None:
        params[key] = type(params[key])(np.ascontiguousarray(values, dtype=dtype).ravel())

    put("vertex_positions", vertices_mm, np.float32)
    put("faces", faces, np.uint32)
    if uv is not None:
        put("vertex_texcoords", uv, np.float32)
    params.update()
    return out


class Scenes:
    """One Mitsuba scene of the test field per camera, re-aimed per exposure (the world origin moved to the
    station). After `aim`: `camera`, `world_from_cam` (3, 3) and `world_origin_mm` (3,) describe that exposure."""

    def __init__(self, mi, render_config: RenderConfig, obj: TestObject, layout: PlateLayout, description: dict):
        self.mi = mi
        self.render_config = render_config
        self.obj = obj
        self.layout = layout
        self.description = description
        self._scenes: dict[tuple, tuple] = {}
        self.camera: CameraModel | None = None

    # -- scene content, shared by every exposure
    def _mesh(self, name: str, vertices_mm: np.ndarray, faces: np.ndarray, uv: np.ndarray | None, props):
        return mesh(self.mi, name, vertices_mm, faces, uv, props)

    def _quads(self, ab_min: np.ndarray, ab_max: np.ndarray, dy_m: float) -> tuple[np.ndarray, np.ndarray]:
        """World vertices (4N, 3) and faces (2N, 3) of one rectangle per target, facing the stations (+Y)."""
        p = self.obj.points_m
        v_obj = plate_points_m(p, rect_ab(ab_min, ab_max), dy_m).reshape(-1, 3)
        v_world = world_mm_from_object_m(v_obj)
        base = 4 * np.arange(len(p))[:, None]
        # (v1 - v0) x (v2 - v0) points along -y world = +Y object: front faces (which emit) face the stations
        faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
        return v_world, faces

    def _disc_fans(self) -> tuple[np.ndarray, np.ndarray]:
        """World vertices (N (1 + DISC_SIDES), 3) and faces (N DISC_SIDES, 3) of one triangle fan per target: a
        regular polygon of the disc's area around the target point, front faces towards the stations (+Y)."""
        n = DISC_SIDES
        theta = 2 * math.pi * np.arange(n) / n
        # circumradius of the regular n-gon whose area is the circle's: its centroid and area are the disc's
        r_m = self.layout.disc_radius_m * math.sqrt(2 * math.pi / (n * math.sin(2 * math.pi / n)))
        ab = np.vstack([[0.0, 0.0], r_m * np.column_stack([np.cos(theta), np.sin(theta)])])
        v_world = world_mm_from_object_m(plate_points_m(self.obj.points_m, ab, 0.0).reshape(-1, 3))
        k = np.arange(n)
        fan = np.column_stack([np.zeros(n, dtype=int), 1 + k, 1 + (k + 1) % n])  # centre, rim k, rim k + 1
        base = (n + 1) * np.arange(len(self.obj.points_m))[:, None, None]
        return v_world, (base + fan[None]).reshape(-1, 3)

    def _build_shapes(self) -> dict:
        mi, lay, rad = self.mi, self.layout, self.description["radiance"]
        black = mi.load_dict({"type": "diffuse", "reflectance": {"type": "rgb", "value": float(rad["black"])}})
        shapes: dict = {}
        # black backing plates (occluders; no emitter)
        v, f = self._quads(lay.plate_min_m, lay.plate_max_m, -lay.backing_offset_m)
        props = mi.Properties()
        props["bsdf"] = black
        shapes["backing"] = self._mesh("backing", v, f, None, props)
        self._vertices_mm = {"backing": v}
        # markers: one atlas, nearest filter so that each module is a sharp square at every scale
        atlas, cell = marker_atlas(lay, self.obj.target_id)
        t = lay.texture_modules
        h, w = atlas.shape
        v, f = self._quads(lay.quiet_min_m, lay.quiet_max_m, 0.0)
        u0, u1 = cell[:, 1] * t / w, (cell[:, 1] + 1) * t / w
        # Mitsuba's bitmap row 0 is v = 0; the atlas is flipped below so that v = 1 is its top row
        v_top, v_bot = 1 - cell[:, 0] * t / h, 1 - (cell[:, 0] + 1) * t / h
        uv = np.stack([np.column_stack([u0, v_bot]), np.column_stack([u1, v_bot]),
                       np.column_stack([u1, v_top]), np.column_stack([u0, v_top])], axis=1).reshape(-1, 2)  # fmt: skip
        white, blk = float(rad["white"]), float(rad["black"])
        texels = np.ascontiguousarray(np.flipud(blk + (white - blk) * atlas)[:, :, None], dtype=np.float32)
        props = mi.Properties()
        props["bsdf"] = black
        texture = {"type": "bitmap", "bitmap": mi.Bitmap(texels), "raw": True, "filter_type": "nearest",
                   "wrap_mode": "clamp"}  # fmt: skip
        props["emitter"] = mi.load_dict({"type": "area", "radiance": texture})
        shapes["markers"] = self._mesh("markers", v, f, uv, props)
        self._vertices_mm["markers"] = v
        # discs: fine polygons of the circle's area, centred on the target point, facing the stations
        v, f = self._disc_fans()
        props = mi.Properties()
        props["bsdf"] = black
        props["emitter"] = mi.load_dict({"type": "area", "radiance": {"type": "rgb", "value": white}})
        shapes["discs"] = self._mesh("discs", v, f, None, props)
        self._vertices_mm["discs"] = v
        return shapes

    def scene(self, camera: CameraModel):
        """(scene, params) for a camera; cached, so exposures of the same camera reuse the scene."""
        key = camera
        if key not in self._scenes:
            mi, rc = self.mi, self.render_config
            rfilter = {"type": rc.rfilter}
            # scalar fallback renders through mi.render: the nearest Mitsuba sampler
            mi_sampler = {"net": "multijitter", "independent": "independent"}[rc.sampler]
            mi_sensor = {
                "type": "perspective",
                **sensor_fields(camera),
                "to_world": mi.ScalarTransform4f(np.eye(4).tolist()),
                "film": {"type": "hdrfilm", "width": camera.width_px, "height": camera.height_px,
                         "pixel_format": "luminance", "component_format": "float32", "rfilter": rfilter},
                "sampler": {"type": mi_sampler, "sample_count": rc.spp},
            }  # fmt: skip
            integ = dict(self.description["integrator"])
            # shapes per scene: aim() moves them, and a mesh shared by two scenes would move in both
            scene = mi.load_dict({"type": "scene", "integrator": integ, "sensor": mi_sensor, **self._build_shapes()})
            self._scenes[key] = (scene, mi.traverse(scene))
        return self._scenes[key]

    def aim(self, exposure: Exposure):
        """The scene of the exposure's camera with the sensor at its station. Returns (scene, params)."""
        scene, params = self.scene(exposure.camera)
        self.camera = exposure.camera
        # The world origin is put at the station: in float32, a camera and targets 11 m from the origin saw their
        # discs 0.0002 px to the right (noise-free, every target, both photos), against 0.00003 px at 0 m — the
        # intersection subtracts large coordinates. Relative to the station the paper's coordinates stay whole
        # millimetres, so moving the scene is exact.
        self.world_origin_mm = world_mm_from_object_m(exposure.position_m)
        self._place_shapes(params, self.world_origin_mm)
        # the ray frame of trace_pixels: world direction = world_from_cam @ (x_px, -c_px, z_px), from the origin
        self.world_from_cam = WORLD_FROM_OBJECT @ np.asarray(exposure.cam_from_object, dtype=float).T
        m = np.eye(4)
        m[:3, :3] = mitsuba_to_world(exposure.cam_from_object)
        params["sensor.to_world"] = self.mi.ScalarTransform4f(m.tolist())
        params.update()
        return scene, params

    def world_mm(self, points_m: np.ndarray) -> np.ndarray:
        """(..., 3) Mitsuba world points in mm of object points (..., 3) m, for the exposure last aimed at."""
        return world_mm_from_object_m(points_m) - self.world_origin_mm

    def _place_shapes(self, params, origin_mm: np.ndarray) -> None:
        """Move every shape of a scene so that the world point origin_mm (3,) becomes the origin."""
        for name in ("backing", "markers", "discs"):
            key = f"{name}.vertex_positions"
            v = self._vertices_mm[name] - origin_mm
            params[key] = type(params[key])(np.ascontiguousarray(v, dtype=np.float32).ravel())

    def crop(self, params, x0: int, y0: int, w: int, h: int) -> None:
        params["sensor.film.crop_offset"] = self.mi.ScalarPoint2u(x0, y0)
        params["sensor.film.crop_size"] = self.mi.ScalarVector2u(w, h)
        params.update()
