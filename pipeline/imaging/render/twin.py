"""Synthetic twins of measured photographs: the network a calibration estimated (each photo's pose, each
camera's interior orientation and lens distortion, the field) rendered through the project's Mitsuba tracer
(tracer.trace_pixels: rays through the camera model, distortion included), so that the same measurement and
adjustment on the twin say what the estimated network alone would give. Needs a JIT variant (llvm or cuda).

A board is one flat emitting rectangle carrying its printed face (testfield/board_image.py), facing the
station; a surveyed field is the project's plates at the surveyed points, facing +Y like the rendered test object
(scene.Scenes). The world is the adjustment's (right-handed: a board's own frame, or WORLD_FROM_OBJECT @ object)
in mm with its origin at the photo's station, as the render stage does it.
"""

from __future__ import annotations

import numpy as np

from ...camera.exposure import Exposure
from ...camera.frames import CV_FROM_CAM, pose_from_opencv
from ...camera.model import CameraModel
from ...config import RenderConfig
from ...testfield.board_image import BoardImage
from ...testfield.grid import TestObject
from ...testfield.plates import PlateLayout, scene_description
from . import tracer
from .scene import WORLD_MM_PER_M, Scenes, mesh

SAMPLER = "net"


def _board_scene(mi, image: BoardImage, origin_world_m: np.ndarray, radiance: dict):
    """A scene of the board's face with the world origin moved to origin_world_m (3,)."""
    x0, y0, x1, y1 = image.extent_m
    corners = np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])
    vertices = (corners - origin_world_m) * WORLD_MM_PER_M
    # row 0 of the texture is y0; the bitmap is flipped below so that v = 1 is that row
    uv = np.array([[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]])
    # An area emitter shines from its front face only, and two coplanar faces of opposite winding hide each other
    # at random: the one face is wound to face the station (its normal is +z for this winding).
    faces = np.array([[0, 1, 2], [0, 2, 3]]) if origin_world_m[2] > 0 else np.array([[0, 2, 1], [0, 3, 2]])
    white, black = float(radiance["white"]), float(radiance["black"])
    texels = np.ascontiguousarray(np.flipud(black + (white - black) * image.texture)[:, :, None], dtype=np.float32)
    props = mi.Properties()
    props["bsdf"] = mi.load_dict({"type": "diffuse", "reflectance": {"type": "rgb", "value": black}})
    texture = {"type": "bitmap", "bitmap": mi.Bitmap(texels), "raw": True, "filter_type": "nearest",
               "wrap_mode": "clamp"}  # fmt: skip
    props["emitter"] = mi.load_dict({"type": "area", "radiance": texture})
    shape = mesh(mi, "board", vertices, faces, uv, props)
    return mi.load_dict({"type": "scene", "board": shape})


def camera_world_from_cam(rvec: np.ndarray) -> np.ndarray:
    """(3, 3) from this package's camera frame (x right, y back, z up) to the adjustment's world, for an OpenCV
    rotation vector (cam_cv = R world + t)."""
    import cv2

    return cv2.Rodrigues(np.asarray(rvec, dtype=float))[0].T @ CV_FROM_CAM


def render_board_photo(mi, image: BoardImage, camera: CameraModel, rvec, tvec, spp: int, seed: int) -> np.ndarray:
    """(H, W) float32 linear radiance of a board photographed by `camera` at the OpenCV pose (rvec, tvec)."""
    import cv2

    rot = cv2.Rodrigues(np.asarray(rvec, dtype=float))[0]
    station = -rot.T @ np.asarray(tvec, dtype=float)
    scene = _board_scene(mi, image, station, scene_description()["radiance"])
    return _trace(mi, scene, camera, camera_world_from_cam(rvec), spp, seed)


def plates_scenes(mi, field_object_m: np.ndarray, ids: np.ndarray, layout: PlateLayout) -> Scenes:
    """The scenes of the project's plates at object points (N, 3) with target ids (N,): built once, per camera,
    and re-aimed for every photo by render_plates_photo."""
    obj = TestObject(np.asarray(field_object_m, float), np.zeros(len(ids), int), np.asarray(ids, int), np.zeros(1))
    return Scenes(mi, RenderConfig(), obj, layout, scene_description())


def render_plates_photo(mi, scenes: Scenes, camera: CameraModel, rvec, tvec, spp: int, seed: int) -> np.ndarray:
    """(H, W) float32 linear radiance of the plates of `scenes` (plates_scenes) seen by `camera` at (rvec, tvec)."""
    cam_from_object, position_m = pose_from_opencv(rvec, tvec)
    scene, _ = scenes.aim(Exposure(camera, position_m, cam_from_object, camera.format_mm))
    return _trace(mi, scene, camera, scenes.world_from_cam, spp, seed)


def _trace(mi, scene, camera: CameraModel, world_from_cam: np.ndarray, spp: int, seed: int) -> np.ndarray:
    pixels = np.arange(camera.width_px * camera.height_px, dtype=np.uint32)
    flat = tracer.trace_pixels(mi, scene, camera, world_from_cam, pixels, seed, spp, SAMPLER)
    return flat.reshape(camera.height_px, camera.width_px)
