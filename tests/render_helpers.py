"""Shared pieces of the render tests: tiny configs (CI-sized films) and image dumps on failure."""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

from pipeline.config import Config, parse_config

REPO = Path(__file__).resolve().parent.parent


IDEAL_SENSOR = {"white_e": None, "read_noise_e": 0.0, "bits": None}


def tiny_config(
    *,
    principal_point_mm=(0.3, -0.2),
    rotation_deg=(0.0, 0.0, 0.0),
    distance_m=100.0,
    spp=16,
    planes=(0.0,),
    x=(0, 2, 1),
    z=(0, 2, 2),
    format_mm=(4.0, 3.2),
    c_mm=100.0,
    station_xz=(1.0, 1.0),
    render: dict | None = None,
) -> Config:
    """A 400 x 320 px camera (10 um) looking at a few targets; disc radius ~1000 / distance_m px."""
    data = {
        "name": "tiny",
        "test_object": {
            "planes_y_m": list(planes),
            "x_m": {"start": x[0], "stop": x[1], "step": x[2]},
            "z_m": {"start": z[0], "stop": z[1], "step": z[2]},
            "target_diameter_m": 0.2,
        },
        "cameras": {
            "tiny": {
                "principal_distance_mm": c_mm,
                "format_mm": list(format_mm),
                "pixel_pitch_um": 10.0,
                "principal_point_mm": list(principal_point_mm),
            }
        },
        # geometry tests want the exact render: the ideal sensor unless a test asks for one
        "render": {"spp": spp, "sensor": IDEAL_SENSOR, **(render or {})},
        "cases": [
            {
                "name": "t",
                "camera": "tiny",
                "stations": [
                    {"position_m": [station_xz[0], distance_m, station_xz[1]], "rotation_deg": list(rotation_deg)},
                    {
                        "position_m": [station_xz[0] + 0.5, distance_m, station_xz[1]],
                        "rotation_deg": list(rotation_deg),
                    },
                ],
            }
        ],
    }
    return parse_config(data)


def disc_centroids_px(image: np.ndarray, uv_px: np.ndarray, radius_px: float) -> np.ndarray:
    """(N, 2) intensity-weighted centroids (OpenCV pixels) in a circular window of 1.3 x the disc radius around
    each predicted centre: the black ring around the disc (0.5 r wide) keeps the marker out of the window."""
    h, w = image.shape
    vv, uu = np.mgrid[0:h, 0:w]
    out = []
    for u, v in uv_px:
        win = (uu - u) ** 2 + (vv - v) ** 2 <= (1.3 * radius_px) ** 2
        wgt = image * win
        out.append([(wgt * uu).sum() / wgt.sum(), (wgt * vv).sum() / wgt.sum()])
    return np.asarray(out)


@contextlib.contextmanager
def dump_on_failure(tmp_path: Path, **images: np.ndarray):
    """On an assertion failure, write the compared images (npy + png) and print their paths."""
    try:
        yield
    except AssertionError:
        import cv2

        from pipeline.imaging.exr import display_png

        for name, img in images.items():
            np.save(tmp_path / f"{name}.npy", img)
            cv2.imwrite(str(tmp_path / f"{name}.png"), display_png(img))
            print(f"image compared: {tmp_path / name}.png (.npy alongside)")
        raise
