"""A seeded config fuzzer and the harness that runs what a user would run on each config without rendering:
`load_config` (the bounded YAML reader, then `parse_config`) and the predict stage (issue 18, "Done when").

`fuzz_configs(seed, n)` gives n plain dicts, as a YAML file would give them: valid configs with random but plausible
values (the schema of pipeline/config.py and docs/config.md: cameras of random c, format, pitch, principal point and
distortion, normal, convergent and rotated station pairs, random test objects, random simulation, compare and render
settings, published figures, orientation from the photos) and mutations of them (out-of-range numbers, wrong types,
huge, negative, zero and non-finite values, missing and unknown keys, very long strings, odd case names, stations
coinciding, behind or between the planes, planes all behind a station, degenerate grids, a target on the base line,
a base too short for the image noise, `base:` links). Config i depends on (seed, i) alone, so one failing config is
rebuilt by its index. `fuzz_texts(seed, n)` gives raw files for the reader: deep nesting, alias bombs, non-UTF-8,
binary and truncated YAML.

`run_fuzz(items)` runs each item in a child process ("spawn") and classifies it:
- accepted: the config loads and predict writes its files, every sigma in them finite and >= 0;
- refused: a PipelineError (ConfigError, AdjustmentError, CasesFailed, ...) with a message: a clean refusal (for
  CasesFailed the cases that went on are checked as for accepted);
- traceback: any other exception; timeout: more than `timeout_s` (10 s); memory: a resident set above `max_rss_mb`
  (2 GB: ru_maxrss after each config, and RLIMIT_AS a little above it so that a runaway allocation fails instead of
  swapping); bad_sigma: a non-finite or negative sigma in the files predict wrote; bad_refusal: a PipelineError
  without a message; crash: the child died.

Which cells are sigmas (checked in comparison.csv and visibility.csv): every column whose name contains "sigma" or
ends in "_mm". In predict's files those are `{method}_{X|Y|Z}_mm` (the five models), `simulation_se_{X|Y|Z}_mm`,
`paper_{sim|pro|pre}_{X|Y|Z}_mm` (the published figures) and `measurable_covariance_{X|Y|Z}_mm`: each must be empty
("does not apply": runfolder writes NaN as an empty cell, and visibility.csv leaves the covariance empty after a
case's first plane) or a finite number >= 0 ("inf", "nan" or a negative number are failures). `centre_distance_m`
must be empty or finite and > 0, every `n_*` count a whole number >= 0, and the files hold one row per case
(visibility.csv one per case and plane).
"""

from __future__ import annotations

import copy
import csv
import math
import multiprocessing
import resource
import tempfile
import time
import traceback
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from pipeline.config import load_config
from pipeline.errors import CasesFailed, PipelineError
from pipeline.stages import predict

REPO = Path(__file__).resolve().parent.parent
SHIPPED = sorted((REPO / "configs").glob("*.yaml"))
TIMEOUT_S = 10.0
MAX_RSS_MB = 2048.0
# Trials of a valid fuzzed config: a handful, because the harness judges a config by its 10 s and 2 GB, and a user's
# valid 10^6-trial simulation rightly takes longer; the paths the fuzzer is after (validation, geometry, the
# models' special cases) do not depend on the trial count. Invalid counts (0, 1, -5, 10^12, ...) are still fuzzed.
MAX_FUZZ_TRIALS = 48

# ------------------------------------------------------------------------------------------------ valid configs


def _r(x: float, nd: int = 3) -> float:
    return round(float(x), nd)


def _name(rng: np.random.Generator) -> str | int:
    pool = ["1", "12", 7, "phi15", "omega-kappa", "r0.5_b", "Case_A", "x" * 64]
    if rng.random() < 0.5:
        return pool[rng.integers(len(pool))]
    alphabet = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-"
    n = int(rng.integers(1, 20))
    return "c" + "".join(alphabet[i] for i in rng.integers(len(alphabet), size=n))


def _camera(rng: np.random.Generator) -> dict[str, Any]:
    """A custom camera: c, format, pitch (at most 200 Mpx), principal point and distortion in plausible ranges."""
    c = _r(rng.uniform(8, 150), 2)
    w = _r(rng.uniform(10, 120), 2)
    h = _r(w * rng.uniform(0.5, 1.0), 2)
    pitch = _r(max(rng.uniform(2, 30), math.sqrt(w * h / 2e8) * 1e3 * 1.01), 2)
    cam: dict[str, Any] = {"principal_distance_mm": c, "format_mm": [w, h], "pixel_pitch_um": pitch}
    if rng.random() < 0.6:
        cam["principal_point_mm"] = [_r(rng.uniform(-0.02, 0.02) * w, 4), _r(rng.uniform(-0.02, 0.02) * h, 4)]
    if rng.random() < 0.5:
        r = math.hypot(w, h) / 2  # the format's half-diagonal: the coefficients scaled to move its corner a little
        dist = {
            "k1": rng.uniform(-0.05, 0.05) / r**2,
            "k2": rng.uniform(-0.01, 0.01) / r**4,
            "k3": rng.uniform(-0.002, 0.002) / r**6,
            "p1": rng.uniform(-1e-3, 1e-3) / r,
            "p2": rng.uniform(-1e-3, 1e-3) / r,
            "b1": rng.uniform(-1e-4, 1e-4),
            "b2": rng.uniform(-1e-4, 1e-4),
        }
        keep = [k for k in dist if rng.random() < 0.7]
        cam["distortion"] = {k: float(f"{dist[k]:.4g}") for k in keep}
    return cam


def _aim(dx: float, dy: float, dz: float) -> tuple[float, float]:
    """(omega, phi) in degrees that turn the optical axis (-Y at zero) towards the object direction (dx, -dy, dz):
    the axis of R_y(kappa) R_z(phi) R_x(omega) is (sin phi, -cos phi cos omega, -cos phi sin omega)."""
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    phi = math.asin(dx / n)
    omega = math.asin(max(-1.0, min(1.0, -dz / n / math.cos(phi))))
    return math.degrees(omega), math.degrees(phi)


def _stations(rng: np.random.Generator, centre: tuple[float, float, float], y_front: float) -> list[dict]:
    """Two stations in front of the test object: a normal case, a convergent pair aimed at the field's centre
    (raised, tilted and rolled at times), or small random rotations."""
    cx, cy, cz = centre
    dist = rng.uniform(2, 60)
    y0 = _r(y_front + dist)
    base = dist * rng.uniform(0.05, 0.6)
    x1 = cx - base / 2 + rng.uniform(-1, 1)
    z0 = cz + rng.uniform(-1, 1)
    kind = rng.random()
    if kind < 0.4:
        return [
            {"position_m": [_r(x1), y0, _r(z0)]},
            {"position_m": [_r(x1 + base), y0, _r(z0)], "rotation_deg": [0, 0, 0]},
        ]
    if kind < 0.8:
        z0 = z0 + (rng.uniform(0, 0.3) * dist if rng.random() < 0.5 else 0.0)
        out = []
        for x in (x1, x1 + base):
            omega, phi = _aim(cx - x, y0 - cy, cz - z0)
            kappa = rng.uniform(-10, 10) if rng.random() < 0.5 else 0.0
            out.append({"position_m": [_r(x), y0, _r(z0)], "rotation_deg": [_r(omega), _r(phi), _r(kappa)]})
        return out
    return [
        {
            "position_m": [_r(x), _r(y0 + rng.uniform(-1, 1)), _r(z0 + rng.uniform(-1, 1))],
            "rotation_deg": [_r(a) for a in rng.uniform(-8, 8, 3)],
        }
        for x in (x1, x1 + base)
    ]


def _published(rng: np.random.Generator, n_planes: int) -> dict[str, Any]:
    pub: dict[str, Any] = {"source": "fuzz"}
    if rng.random() < 0.8:
        pub["n_points"] = [int(v) for v in rng.integers(0, 200, n_planes)]
    for key in ("sim_mm", "pro_mm", "pre_mm"):
        if rng.random() < 0.8:
            pub[key] = [_r(v, 1) for v in rng.uniform(0.1, 50, 3)]
    if rng.random() < 0.5:
        pub["coverage_m"] = {
            k: (None if rng.random() < 0.2 else _r(rng.uniform(-12, 25), 1)) for k in ("H1B", "H2B", "V1B", "V2B")
        }
    if rng.random() < 0.3:
        pub["note"] = "printed values"
    return pub


def _orientation(rng: np.random.Generator, n_targets: int) -> Any:
    if rng.random() < 0.5:
        return "known"
    which = rng.random()
    if which < 0.3:
        control: dict[str, Any] = {"pattern": "corners4"}
    elif which < 0.6:
        control = {"pattern": "spread8"}
    elif which < 0.8:
        control = {"pattern": "every_nth", "every_nth": int(rng.integers(1, 6))}
    else:
        k = int(min(n_targets, rng.integers(4, 9)))
        control = {"ids": [int(i) for i in rng.choice(n_targets, size=k, replace=False)]}
    return {
        "method": "photos",
        "control": control,
        "control_sigma_mm": _r(rng.uniform(0, 5)),
        "control_noise_seed": int(rng.integers(0, 1000)),
    }


def _block(rng: np.random.Generator, stations: list[dict], n_targets: int) -> tuple[list[dict], dict[str, Any]]:
    """A strip or ring: the pair's stations continued along their base (2 to 6 in all), and an `adjustment:`
    block with its control (as an orientation's) and random settings."""
    a, b = (np.asarray(s["position_m"], dtype=float) for s in stations)
    n = int(rng.integers(2, 7))
    out = [dict(stations[k % 2], position_m=[_r(x) for x in a + k * (b - a)]) for k in range(n)]
    control = _orientation(rng, n_targets)
    block: dict[str, Any] = {
        "models": "ring" if n >= 3 and rng.random() < 0.3 else "strip",
        "control": control["control"] if isinstance(control, dict) else {"pattern": "corners4"},
        "control_sigma_mm": _r(rng.uniform(0, 2)) if rng.random() < 0.5 else 0.0,
        "approaches": [str(x) for x in rng.choice(list("ACDEF"), size=int(rng.integers(1, 4)), replace=False)],
        "weightings": [int(x) for x in rng.choice(7, size=int(rng.integers(1, 4)), replace=False) + 1],
        "projector_sigma_mrad": _r(rng.uniform(0, 2)) if rng.random() < 0.3 else 0.0,
        "repetitions": int(rng.integers(0, 60)),
    }
    if rng.random() < 0.3:
        block["gross_errors"] = {"count": int(rng.integers(0, 5)), "size_sigma": _r(rng.uniform(3, 10))}
    elif rng.random() < 0.3:
        block["model_measurements"] = "independent"
    return out, block


def _sensor(rng: np.random.Generator) -> dict[str, Any]:
    if rng.random() < 0.3:
        return {"white_e": None, "read_noise_e": 0, "bits": None}
    white = _r(rng.uniform(1000, 50000), 0)
    return {
        "white_e": white,
        "full_well_e": _r(white * rng.uniform(1.0, 2.0), 0),
        "read_noise_e": _r(rng.uniform(0, 20)),
        "bits": int(rng.integers(8, 17)),
        "blur_sigma_px": _r(rng.uniform(0, 1)),
    }


def valid_config(rng: np.random.Generator) -> dict[str, Any]:
    """A random config that should load (it may still be refused where the geometry says so)."""
    n_planes = int(rng.integers(1, 5))
    planes = sorted({_r(rng.uniform(-2, 4), 2) for _ in range(n_planes)})
    nx, nz = int(rng.integers(2, 11)), int(rng.integers(1, 9))
    sx, sz = _r(rng.uniform(0.5, 3), 2), _r(rng.uniform(0.3, 2), 2)
    x0, z0 = _r(rng.uniform(-5, 5), 2), _r(rng.uniform(-2, 2), 2)
    # the plates (3 d by 1.5 d, scenes/three_plane.yaml) must be narrower than the grid steps
    d = _r(min(sx / 3, sz / 1.5 if nz > 1 else 1.0) * rng.uniform(0.3, 0.9), 3)
    test_object = {
        "planes_y_m": planes,
        "x_m": {"start": x0, "stop": _r(x0 + (nx - 1) * sx), "step": sx},
        "z_m": {"start": z0, "stop": _r(z0 + (nz - 1) * sz), "step": sz},
        "target_diameter_m": d,
    }
    n_targets = len(planes) * nx * nz
    centre = (x0 + (nx - 1) * sx / 2, sum(planes) / len(planes), z0 + (nz - 1) * sz / 2)
    cameras: dict[str, Any] = {}
    for k in range(int(rng.integers(0, 3))):
        if rng.random() < 0.4:
            cameras[f"cam{k}"] = {"preset": ["C-120", "P-31"][k % 2], "pixel_pitch_um": _r(rng.uniform(5, 30), 1)}
        else:
            cameras[f"cam{k}"] = _camera(rng)
    camera_names = ["C-120", "P-31", *cameras]
    cases, used = [], set()
    for _ in range(int(rng.integers(1, 5))):
        name = _name(rng)
        if str(name) in used:
            continue
        used.add(str(name))
        cam = camera_names[rng.integers(len(camera_names))]
        case: dict[str, Any] = {"name": name, "camera": cam, "stations": _stations(rng, centre, max(planes))}
        if rng.random() < 0.3:
            fmt = cameras.get(cam, {}).get("format_mm") or ([80, 60] if cam == "C-120" else [117, 90])
            case["coverage_mm"] = [_r(f * rng.uniform(0.5, 1.5), 1) for f in fmt]
        if rng.random() < 0.3:
            case["published"] = _published(rng, len(planes))
        if rng.random() < 0.25:
            case["orientation"] = _orientation(rng, n_targets)
        if rng.random() < 0.15:  # a strip or ring instead: no stereo settings beside its block
            case["stations"], case["adjustment"] = _block(rng, case["stations"], n_targets)
            for key in ("coverage_mm", "published", "orientation"):
                case.pop(key, None)
        cases.append(case)
    cfg: dict[str, Any] = {
        "name": str(_name(rng)),
        "image_sigma_um": _r(rng.uniform(0.1, 20), 2),
        "simulation": {"trials": int(rng.integers(2, MAX_FUZZ_TRIALS + 1)), "seed": int(rng.integers(0, 2**32))},
        "test_object": test_object,
        "cases": cases,
    }
    if cameras:
        cfg["cameras"] = cameras
    if rng.random() < 0.5:
        cfg["compare"] = {
            "comparator_sigma_um": _r(rng.uniform(0.1, 10)),
            "comparator_repetitions": int(rng.integers(1, 30)),
            "image_repetitions": "auto" if rng.random() < 0.5 else int(rng.integers(1, 10)),
            "target_halfwidth": _r(rng.uniform(0.01, 0.5)),
            "max_image_repetitions": int(rng.integers(1, 60)),
            "seed": int(rng.integers(0, 100)),
        }
    if rng.random() < 0.5:
        cfg["render"] = {
            "spp": int(2 ** rng.integers(0, 11)),
            "edge_spp": int([0, 2 ** rng.integers(0, 15)][rng.random() < 0.8]),
            "sampler": ["net", "independent"][rng.integers(2)],
            "rim": ["exact", "traced"][rng.integers(2)],
            "roi": bool(rng.random() < 0.5),
            "roi_margin_px": int(rng.integers(0, 20)),
            "variant": "auto",
            "seed": int(rng.integers(0, 100)),
            "sensor": _sensor(rng),
        }
    return cfg


def shipped_config(rng: np.random.Generator) -> dict[str, Any]:
    """One of configs/*.yaml as its file gives it (a `base:` made absolute), at a few trials and cases."""
    path = SHIPPED[rng.integers(len(SHIPPED))]
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    if "base" in data:
        data["base"] = str(path.parent / data["base"])
        return data  # the cases come from the base: its trial count too (the paper's 10,000 take ~2 s)
    data.setdefault("simulation", {})["trials"] = int(rng.integers(2, MAX_FUZZ_TRIALS + 1))
    k = int(rng.integers(1, len(data["cases"]) + 1))
    data["cases"] = data["cases"][:k]
    return data


# ---------------------------------------------------------------------------------------------------- mutations

LONG = "x" * 100_000
BAD_VALUES: tuple[Any, ...] = (
    0,
    -1,
    -0.5,
    -1e9,
    1e300,
    10**30,
    2**63,
    1e-300,
    float("nan"),
    float("inf"),
    float("-inf"),
    "nan",
    "inf",
    "1e3",
    "abc",
    "",
    True,
    False,
    None,
    [],
    {},
    [1, 2, 3, 4],
    {"a": 1},
    LONG,
    "\u00e9\u4e2d\U0001f600",
    1.5,
)


def _mappings(node: Any, path: tuple = ()) -> list[tuple[tuple, dict]]:
    out = []
    if isinstance(node, dict):
        out.append((path, node))
        for k, v in node.items():
            out.extend(_mappings(v, (*path, k)))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.extend(_mappings(v, (*path, i)))
    return out


def _leaves(node: Any, path: tuple = ()) -> list[tuple]:
    if isinstance(node, dict):
        return [p for k, v in node.items() for p in _leaves(v, (*path, k))] or [path]
    if isinstance(node, list):
        return [p for i, v in enumerate(node) for p in _leaves(v, (*path, i))] or [path]
    return [path]


def _set(cfg: dict, path: tuple, value: Any) -> None:
    node = cfg
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value


def _pick(rng: np.random.Generator, seq: list | tuple) -> Any:
    return seq[int(rng.integers(len(seq)))]


def _case(rng: np.random.Generator, cfg: dict) -> dict | None:
    cases = cfg.get("cases")
    if isinstance(cases, list) and cases and isinstance(cases[0], dict):
        return _pick(rng, cases)
    return None


def m_leaf_value(rng, cfg):
    leaves = [p for p in _leaves(cfg) if p]
    if leaves:
        _set(cfg, _pick(rng, leaves), copy.deepcopy(_pick(rng, BAD_VALUES)))


def m_delete_key(rng, cfg):
    maps = [(p, m) for p, m in _mappings(cfg) if m]
    if maps:
        _, m = _pick(rng, maps)
        del m[_pick(rng, list(m))]


def m_unknown_key(rng, cfg):
    _, m = _pick(rng, _mappings(cfg))
    m[_pick(rng, ["simulaton", "Trials", "extra", "position", "sigma", "k4", LONG[:300], "__class__"])] = 1


def m_section_type(rng, cfg):
    key = _pick(rng, ["cases", "cameras", "test_object", "simulation", "compare", "render", "name", "image_sigma_um"])
    cfg[key] = copy.deepcopy(_pick(rng, BAD_VALUES))


def m_odd_case_name(rng, cfg):
    case = _case(rng, cfg)
    if case is not None:
        case["name"] = _pick(
            rng,
            [
                "../../x",
                "/abs/path",
                "..",
                ".",
                ".hidden",
                "a/b",
                "a\\b",
                "a b",
                "",
                "x" * 65,
                "\u00e9t\u00e9",
                "con",
                "-x",
                "_x",
                "a\nb",
                3.5,
                None,
                ["a"],
                True,
                10**20,
            ],
        )


def m_stations_coincide(rng, cfg):
    case = _case(rng, cfg)
    if case is not None and isinstance(case.get("stations"), list) and len(case["stations"]) == 2:
        case["stations"][1] = copy.deepcopy(case["stations"][0])
        if rng.random() < 0.5 and isinstance(case["stations"][1], dict):
            pos = case["stations"][1].get("position_m")
            if isinstance(pos, list) and len(pos) == 3 and isinstance(pos[0], float | int):
                pos[0] = pos[0] + _pick(rng, [1e-4, 9e-4, 1e-3, 2e-3])


def _planes(cfg: dict) -> list[float]:
    to = cfg.get("test_object")
    planes = to.get("planes_y_m") if isinstance(to, dict) else None
    if isinstance(planes, list) and planes and all(isinstance(v, float | int) for v in planes):
        return [float(v) for v in planes]
    return [0.0, 2.0, 3.0]


def m_station_among_planes(rng, cfg):
    """A station behind the farthest plane, between two planes, or in the front plane itself."""
    case = _case(rng, cfg)
    planes = _planes(cfg)
    if case is None or not isinstance(case.get("stations"), list) or not case["stations"]:
        return
    station = _pick(rng, case["stations"])
    if isinstance(station, dict) and isinstance(station.get("position_m"), list) and len(station["position_m"]) == 3:
        y = _pick(rng, [min(planes) - rng.uniform(0.1, 20), max(planes), (min(planes) + max(planes)) / 2 + 1e-3])
        station["position_m"][1] = _r(y)


def m_planes_behind(rng, cfg):
    """Every plane beyond the stations (the cameras look away from all of them)."""
    to = cfg.get("test_object")
    case = _case(rng, cfg)
    if isinstance(to, dict) and case is not None:
        try:
            y = max(float(s["position_m"][1]) for s in case["stations"])
        except (KeyError, TypeError, ValueError, IndexError):
            return
        to["planes_y_m"] = [_r(y + 1 + k) for k in range(int(rng.integers(1, 4)))]


def m_turned_away(rng, cfg):
    case = _case(rng, cfg)
    if case is not None and isinstance(case.get("stations"), list) and case["stations"]:
        station = _pick(rng, case["stations"])
        if isinstance(station, dict):
            station["rotation_deg"] = _pick(
                rng, [[0, 180, 0], [95, 0, 0], [0, 90, 0], [0, -120, 30], [720, 0, 0], [1e9, 0, 0], [0, 89.9, 0]]
            )


def m_degenerate_grid(rng, cfg):
    to = cfg.setdefault("test_object", {}) if isinstance(cfg.get("test_object", {}), dict) else None
    if to is None:
        return
    axis = _pick(rng, ["x_m", "z_m"])
    to[axis] = _pick(
        rng,
        [
            {"start": 0, "stop": 1, "step": 0},
            {"start": 0, "stop": 1, "step": -1},
            {"start": 5, "stop": 1, "step": 1},
            {"start": 0, "stop": 0, "step": 1},
            {"start": 0, "stop": 1e7, "step": 1},
            {"start": 0, "stop": 1, "step": 1e-12},
            {"start": 0, "stop": 9999, "step": 1},
            {"start": 0, "stop": 99.99, "step": 0.01},
            {"start": 0, "stop": float("inf"), "step": 1},
            {"start": -1e308, "stop": 1e308, "step": 1e307},
            {"start": 0, "stop": 1},
            {"start": 0, "step": 1},
            {"start": 0, "stop": 1e-300, "step": 1e-300},
        ],
    )
    if rng.random() < 0.3:
        to["planes_y_m"] = _pick(rng, [[], [0, 0], [1.0] * 3, list(range(200)), [-1e9, 1e9], [0.0, 1e-12]])
    if rng.random() < 0.2:
        to["target_diameter_m"] = _pick(rng, [0, -0.2, 1e-9, 50, 1e12])


def m_camera_extreme(rng, cfg):
    cameras = cfg.get("cameras")
    if not isinstance(cameras, dict) or not cameras:
        cfg["cameras"] = cameras = {"odd": {"preset": "P-31"}}
        case = _case(rng, cfg)
        if case is not None:
            case["camera"] = "odd"
    cam = cameras[_pick(rng, list(cameras))]
    if not isinstance(cam, dict):
        return
    key, values = _pick(
        rng,
        [
            ("principal_distance_mm", [1e-9, 1e-3, 0.5, 1e5, 1e9, -64]),
            ("pixel_pitch_um", [1e-6, 1e-3, 0.05, 1e4, 1e9]),
            ("format_mm", [[1e-6, 1e-6], [1e5, 1e5], [1e9, 1], [80], [80, 60, 1], [0.001, 0.001]]),
            ("principal_point_mm", [[1e6, 0], [-500, 500], [40.1, 0], [0, -30.5], [1e-3, 1e-3]]),
            (
                "distortion",
                [
                    {"k1": 1.0},
                    {"k1": -1e-2},
                    {"k2": 1e3},
                    {"k3": -1e6},
                    {"p1": 1.0},
                    {"b1": -1.0},
                    {"b1": -0.999999},
                    {"b2": 10.0},
                    {"k1": 1e300},
                    {"k4": 0},
                ],
            ),
            ("preset", ["RC-30", [], {"a": 1}, None, 7, "c-120"]),
        ],
    )
    cam[key] = copy.deepcopy(_pick(rng, values))


def m_trials(rng, cfg):
    sim = cfg.setdefault("simulation", {})
    if isinstance(sim, dict):
        sim["trials"] = _pick(rng, [0, 1, -5, 10**12, 10_000_001, 2**70, 1.5, "many", None, [10], float("nan"), 3.0])
        if rng.random() < 0.3:
            sim["seed"] = _pick(rng, [-1, 2**200, 1.5, "seed", None])


def m_small_numbers(rng, cfg):
    key = _pick(
        rng,
        [
            "image_sigma_um",
            "compare.comparator_sigma_um",
            "compare.target_halfwidth",
            "compare.max_image_repetitions",
            "compare.image_repetitions",
            "render.spp",
            "render.edge_spp",
            "render.sensor.bits",
            "render.sensor.white_e",
            "render.sensor.full_well_e",
            "render.sensor.read_noise_e",
            "render.roi_margin_px",
        ],
    )
    node = cfg
    parts = key.split(".")
    for p in parts[:-1]:
        if not isinstance(node.get(p), dict):
            node[p] = {}
        node = node[p]
    node[parts[-1]] = _pick(rng, [0, -1, 1e-300, 1e300, 3, 1000, 1023, 2**40, 25, 0.5, 1.0, "auto", None])


def m_published(rng, cfg):
    case = _case(rng, cfg)
    if case is None:
        return
    pub = case.setdefault("published", {}) if isinstance(case.get("published", {}), dict) else {}
    key, values = _pick(
        rng,
        [
            ("n_points", [[-1, 5, 5], [10**9] * 3, [1], [], [0, 0, 0], [1.5, 2, 3]]),
            ("sim_mm", [[-1, 2, 3], [0, 0, 0], [0.01, 0.01, 0.01], [1e300, 1, 1], [1, 2]]),
            ("pro_mm", [[-1, 2, 3], [0, 0, 0], [0.01, 0.01, 0.01], [0.04, 0.04, 0.04], [1e300, 1, 1]]),
            ("pre_mm", [[-1, 2, 3], [0, 0, 0], [0.01, 0.01, 0.01]]),
            ("coverage_m", [{"H1B": 1e300}, {"H1B": 30, "H2B": -30, "V1B": 5, "V2B": -5}, {"X": 1}, [1, 2]]),
            ("source", [LONG, None, 5]),
        ],
    )
    pub[key] = copy.deepcopy(_pick(rng, values))


def m_orientation(rng, cfg):
    case = _case(rng, cfg)
    if case is not None:
        case["orientation"] = copy.deepcopy(
            _pick(
                rng,
                [
                    "photos",
                    "sideways",
                    {"method": "photos"},
                    {"method": "known", "control": {"pattern": "corners4"}},
                    {"method": "photos", "control": {"pattern": "corners4", "ids": [0, 1, 2, 3]}},
                    {"method": "photos", "control": {"ids": [0, 1, 2, 10**6]}},
                    {"method": "photos", "control": {"ids": [0, 1, 2, 3]}},
                    {"method": "photos", "control": {"ids": [0, 0, 1, 2]}},
                    {"method": "photos", "control": {"pattern": "every_nth"}},
                    {"method": "photos", "control": {"pattern": "every_nth", "every_nth": 10**6}},
                    {"method": "photos", "control": {"pattern": "spread8"}, "control_sigma_mm": -1},
                ],
            )
        )


def m_base(rng, cfg):
    cfg["base"] = _pick(
        rng,
        [
            "nowhere.yaml",
            "/etc/passwd",
            "config.yaml",
            str(REPO / "pyproject.toml"),
            str(_pick(rng, SHIPPED)),
            ["a.yaml"],
            5,
            "",
            str(REPO / "configs"),
        ],
    )


def m_base_line(rng, cfg):
    """Singular geometry: the second station straight behind the first along the optical axis, both on the line
    through a target (normal-case orientation): that target's two rays coincide."""
    to = cfg.get("test_object")
    case = _case(rng, cfg)
    if not isinstance(to, dict) or case is None:
        return
    try:
        x, z = float(to["x_m"]["start"]), float(to["z_m"]["start"])
        y = max(float(v) for v in to["planes_y_m"]) + rng.uniform(3, 20)
    except (KeyError, TypeError, ValueError):
        return
    case["stations"] = [{"position_m": [x, _r(y + rng.uniform(1, 5)), z]}, {"position_m": [x, _r(y), z]}]


def m_short_base(rng, cfg):
    """A base of a few mm far from the object: the parallax is of the order of the image noise."""
    case = _case(rng, cfg)
    if case is None or not isinstance(case.get("stations"), list) or len(case["stations"]) != 2:
        return
    try:
        x, y, z = (float(v) for v in case["stations"][0]["position_m"])
    except (KeyError, TypeError, ValueError):
        return
    b = _pick(rng, [1e-3, 2e-3, 5e-3])
    case["stations"] = [{"position_m": [x, y + 30, z]}, {"position_m": [x + b, y + 30, z]}]
    cfg["image_sigma_um"] = _pick(rng, [5.0, 20.0])


def m_many_cases(rng, cfg):
    case = _case(rng, cfg)
    if case is not None:
        cfg["cases"] = [dict(copy.deepcopy(case), name=f"n{i}") for i in range(int(rng.integers(5, 12)))]
        if rng.random() < 0.3:
            cfg["cases"].append(copy.deepcopy(cfg["cases"][0]))  # a duplicate name


def m_stations_count(rng, cfg):
    case = _case(rng, cfg)
    if case is not None and isinstance(case.get("stations"), list):
        st = case["stations"]
        case["stations"] = _pick(
            rng,
            [
                [],
                st[:1],
                st + st[:1],
                {"position_m": [0, 1, 2]},
                "two",
                [1, 2],
                [{"position_m": [0, 1]}, {"position_m": [1, 1, 1, 1]}],
            ],
        )


MUTATIONS: dict[str, Callable[[np.random.Generator, dict], None]] = {
    f.__name__[2:]: f
    for f in (
        m_leaf_value,
        m_delete_key,
        m_unknown_key,
        m_section_type,
        m_odd_case_name,
        m_stations_coincide,
        m_station_among_planes,
        m_planes_behind,
        m_turned_away,
        m_degenerate_grid,
        m_camera_extreme,
        m_trials,
        m_small_numbers,
        m_published,
        m_orientation,
        m_base,
        m_base_line,
        m_short_base,
        m_many_cases,
        m_stations_count,
    )
}


def fuzz_config(seed: int, index: int) -> tuple[dict[str, Any], tuple[str, ...]]:
    """Config `index` of the stream `seed` and the names of the mutations applied to it."""
    rng = np.random.default_rng([seed, index])
    cfg = shipped_config(rng) if rng.random() < 0.08 else valid_config(rng)
    u = rng.random()
    n_mut = 0 if u < 0.3 else 1 if u < 0.75 else int(rng.integers(2, 4))
    names = tuple(_pick(rng, list(MUTATIONS)) for _ in range(n_mut))
    for name in names:
        MUTATIONS[name](rng, cfg)
    return cfg, names


def fuzz_configs(seed: int, n: int) -> list[dict[str, Any]]:
    """n fuzzed configs (plain dicts, as a YAML file would give them), config i from (seed, i) alone."""
    return [fuzz_config(seed, i)[0] for i in range(n)]


def fuzz_texts(seed: int, n: int) -> list[bytes]:
    """n raw config files for the reader: deep nesting, alias bombs, non-UTF-8, binary, truncated and odd YAML."""
    rng = np.random.default_rng([seed, 1 << 20])
    good = yaml.safe_dump(valid_config(rng), sort_keys=False).encode()
    depth = int(rng.integers(500, 5000))
    makers = [
        lambda: b"cases: " + b"[" * depth + b"]" * depth + b"\n",
        lambda: b"cases: " + b"{a: " * depth + b"1" + b"}" * depth + b"\n",
        lambda: (
            b"a: &a [x, x, x, x, x, x, x, x]\n"
            + b"".join(
                b"a%d: &a%d [%s]\n" % (i, i, b", ".join([b"*a" if i == 1 else b"*a%d" % (i - 1)] * 8))
                for i in range(1, 10)
            )
        ),
        lambda: "name: Gru\u00df\n".encode("latin-1") + good,
        lambda: bytes(rng.integers(0, 256, int(rng.integers(1, 4000)), dtype=np.uint8)),
        lambda: good[: int(rng.integers(1, len(good)))],
        lambda: b"\xef\xbb\xbf" + good,
        lambda: b"\t" + good,
        lambda: b"",
        lambda: b"--- 1\n--- 2\n",
        lambda: b"name: !!python/object/apply:os.system ['echo hi']\n" + good,
        lambda: b"cases: *undefined\n",
        lambda: b"a: 1\na: 2\n" + good,
        lambda: b"? [a, b]\n: 1\n" + good,
        lambda: good.replace(b"name:", b"name: &n", 1).replace(b"\nname", b"\nname2: *n\nname", 1),
        lambda: b"\x00" * 10 + good,
        lambda: "cases:\n  - name: \u00e9\n".encode("utf-16"),
        lambda: b"x: " + b"9" * 5000 + b"\n" + good,
    ]
    return [makers[i % len(makers)]() for i in range(n)]


# ------------------------------------------------------------------------------------------------ output checks


def _is_sigma(column: str) -> bool:
    return "sigma" in column or column.endswith("_mm")


def check_outputs(run_dir: Path, case_names: list[str], n_planes: int) -> list[str]:
    """What is wrong with the comparison.csv and visibility.csv predict wrote (module docstring); [] when nothing.
    case_names: the cases expected in comparison.csv; n_planes: the test object's planes."""
    problems: list[str] = []
    for name, per_case in (("comparison.csv", 1), ("visibility.csv", n_planes)):
        path = run_dir / name
        if not path.is_file():
            problems.append(f"{name}: missing")
            continue
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
        names = [r["case"] for r in rows]
        expected = [c for c in case_names for _ in range(per_case)]
        if name == "comparison.csv" and names != expected:
            problems.append(f"{name}: cases {names}, expected {expected}")
        if name == "visibility.csv" and not set(names) <= set(case_names):
            problems.append(f"{name}: cases {sorted(set(names))} not among {case_names}")
        for row in rows:
            for col, cell in row.items():
                if cell in ("", None):
                    continue
                if _is_sigma(col) or col == "centre_distance_m":
                    try:
                        v = float(cell)
                    except ValueError:
                        problems.append(f"{name}: case {row['case']}: {col} = {cell!r} is not a number")
                        continue
                    if not math.isfinite(v) or v < 0 or (col == "centre_distance_m" and v == 0):
                        problems.append(f"{name}: case {row['case']}: {col} = {cell}")
                elif col.startswith("n_") and not (cell.isdigit()):
                    problems.append(f"{name}: case {row['case']}: {col} = {cell!r} is not a count")
    return problems


# --------------------------------------------------------------------------------------------------- the harness


@dataclass
class Outcome:
    """How one fuzzed item ended (module docstring): kind, the error's class and first line, seconds, peak RSS."""

    index: int
    kind: str
    error_class: str = ""
    message: str = ""
    seconds: float = 0.0
    max_rss_mb: float = 0.0
    detail: str = ""  # a traceback, or the output problems
    warnings: list[str] = field(default_factory=list)


def _vm_size_bytes() -> int:
    with open("/proc/self/status", encoding="ascii") as fh:
        for line in fh:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


def _run_one(payload: dict | bytes) -> dict[str, Any]:
    """Load the item as a user's file and predict it, in this (child) process; a dict of Outcome's fields."""
    out: dict[str, Any] = {"kind": "accepted"}
    with tempfile.TemporaryDirectory(prefix="fuzz-") as tmp, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        t0 = time.perf_counter()
        config = None
        run_dir = Path(tmp) / "run"
        try:
            path = dump_item(payload, Path(tmp) / "config.yaml")  # an item that cannot be written is a traceback too
            config = load_config(path)
            predict.main(config, run_dir, show_progress=False, workers=1)
        except PipelineError as exc:
            out.update(
                kind="refused" if str(exc).strip() else "bad_refusal", error_class=type(exc).__name__, message=str(exc)
            )
            if not isinstance(exc, CasesFailed):
                config = None  # nothing written to check
        except MemoryError as exc:
            out.update(kind="memory", error_class=type(exc).__name__, message=str(exc), detail=traceback.format_exc())
            config = None
        except Exception as exc:  # noqa: BLE001 - what the fuzzer is looking for
            out.update(
                kind="traceback",
                error_class=type(exc).__name__,
                message=str(exc)[:2000],
                detail=traceback.format_exc()[-2500:],
            )
            config = None
        out["seconds"] = time.perf_counter() - t0
        if config is not None:
            problems = check_outputs(run_dir, [c.name for c in config.cases], len(config.test_object.planes_y_m))
            if problems:
                out.update(kind="bad_sigma", detail="\n".join(problems))
        out["warnings"] = sorted({f"{w.category.__name__}: {w.message}" for w in caught})
    out["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


WARM_UP = {
    "cases": [
        {"name": "w", "camera": "C-120", "stations": [{"position_m": [11.4, 20, 2]}, {"position_m": [12.6, 20, 2]}]}
    ],
    "simulation": {"trials": 4},
}


def _worker(conn, max_rss_mb: float) -> None:
    """Child process: run items sent on `conn` until None. RLIMIT_AS is set a little above the RSS limit over what
    the process maps after its imports and a first predict (which loads the lazy modules), so that a runaway
    allocation raises MemoryError here rather than exhausting the machine."""
    _run_one(WARM_UP)
    headroom = int((max_rss_mb + 1024) * 2**20)
    resource.setrlimit(resource.RLIMIT_AS, (_vm_size_bytes() + headroom, resource.RLIM_INFINITY))
    conn.send("ready")
    while True:
        item = conn.recv()
        if item is None:
            return
        conn.send(_run_one(item))


class _Child:
    def __init__(self, max_rss_mb: float):
        ctx = multiprocessing.get_context("spawn")
        self.conn, child_conn = ctx.Pipe()
        self.process = ctx.Process(target=_worker, args=(child_conn, max_rss_mb), daemon=True)
        self.process.start()
        child_conn.close()
        if not self.conn.poll(120) or self.conn.recv() != "ready":
            self.stop()
            raise RuntimeError("the fuzz worker did not start")

    def stop(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join()
        self.conn.close()


def dump_item(item: dict | bytes, path: Path) -> Path:
    """Write a fuzzed item where a user can reproduce it (`python -m pipeline predict PATH`)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(item, bytes):
        path.write_bytes(item)
    else:
        path.write_text(yaml.safe_dump(item, sort_keys=False, allow_unicode=True), encoding="utf-8")
    return path


def run_fuzz(
    items: list[dict | bytes],
    timeout_s: float = TIMEOUT_S,
    max_rss_mb: float = MAX_RSS_MB,
    dump_dir: Path | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[Outcome]:
    """Every item through load_config and predict in a child process (module docstring). An item that times out,
    crashes the child or leaves it above max_rss_mb gets a fresh child for the next one. Items that fail are
    written to dump_dir as fuzz-<index>.yaml (the outcome's detail names the file)."""
    outcomes: list[Outcome] = []
    child = _Child(max_rss_mb)
    try:
        for i, item in enumerate(items):
            try:
                child.conn.send(item)
                if child.conn.poll(timeout_s):
                    res = child.conn.recv()
                    outcome = Outcome(index=i, **res)
                    if outcome.max_rss_mb > max_rss_mb and outcome.kind in ("accepted", "refused"):
                        outcome.kind = "memory"
                        outcome.detail = f"resident set {outcome.max_rss_mb:.0f} MB > {max_rss_mb:.0f} MB"
                else:
                    outcome = Outcome(index=i, kind="timeout", seconds=timeout_s, detail=f"no answer in {timeout_s} s")
            except (EOFError, BrokenPipeError, ConnectionResetError) as exc:
                outcome = Outcome(index=i, kind="crash", detail=f"child died: {exc!r} (exit {child.process.exitcode})")
            if outcome.kind in ("timeout", "crash", "memory"):
                child.stop()
                child = _Child(max_rss_mb)
            if outcome.kind not in ("accepted", "refused") and dump_dir is not None:
                path = dump_item(item, dump_dir / f"fuzz-{i}.yaml")
                outcome.detail = f"reproduce: python -m pipeline predict {path}\n{outcome.detail}"
            outcomes.append(outcome)
            if progress is not None:
                progress(i)
    finally:
        try:
            child.conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        child.process.join(5)
        child.stop()
    return outcomes


# Failures whose cause lies outside the config boundary and the predict path (files this test's owners may not
# edit), each filed with its fix: (error class, a function named in the traceback). Each is held by a strict xfail
# in tests/test_fuzz.py, which starts failing once the fix lands, so that the entry is removed with it.
def describe(outcomes: list[Outcome]) -> str:
    """One paragraph per failed outcome: index, kind, class, message and detail."""
    lines = []
    for o in outcomes:
        lines.append(f"[{o.index}] {o.kind} {o.error_class}: {o.message[:300]}\n{o.detail}")
    return "\n\n".join(lines)


__all__ = [
    "Outcome",
    "check_outputs",
    "describe",
    "fuzz_config",
    "fuzz_configs",
    "fuzz_texts",
    "run_fuzz",
]
