"""Geometry of the render stage: frames, pixel convention, camera mapping, occlusion truth, marker identity.

Tolerances: centroid − projection is pinned at < 0.01 px worst case over every visible target with 256 spp,
where the render's own sampling noise is ~0.001 px RMS (bench_render.py prints it per spp). The tilt bias of a
disc imaged as an ellipse is ρ² sin 2α / (2c) ≈ 1e-5 px here (ρ = 10 px, α ≤ 0.3°), far below the tolerance.
"""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.camera.exposure import case_exposures
from pipeline.camera.frames import WORLD_FROM_OBJECT
from pipeline.camera.model import CameraModel
from pipeline.config import CameraConfig
from pipeline.imaging.exr import display_png
from pipeline.imaging.render.renderer import Renderer
from pipeline.imaging.render.scene import MITSUBA_TO_OPENCV_PX, WORLD_MM_PER_M, mitsuba_to_world
from pipeline.imaging.render.truth import disc_rim_pixels, truth_table

from .render_helpers import disc_centroids_px, dump_on_failure, tiny_config

VARIANTS = ["auto", "scalar_rgb"]


def test_pixel_convention_formulas():
    cam = CameraConfig(name="c", principal_distance_mm=50, format_mm=(4.0, 3.0), pixel_pitch_um=10,
                       principal_point_mm=(0.25, -0.1))  # fmt: skip
    film = CameraModel.of(cam)
    assert (film.width_px, film.height_px) == (400, 300)
    # centres at integers: the format centre is at ((W-1)/2, (H-1)/2); the principal point is offset in film axes
    assert film.cx_px == pytest.approx(199.5 + 25.0)
    assert film.cy_px == pytest.approx(149.5 + 10.0)  # z down by 0.1 mm -> v larger by 10 px
    film_mm = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [-0.37, 0.81]])
    uv = film.pixel_from_film(film_mm)
    np.testing.assert_allclose(uv[0], [film.cx_px, film.cy_px])
    np.testing.assert_allclose(uv[1] - uv[0], [100.0, 0.0])  # +x right
    np.testing.assert_allclose(uv[2] - uv[0], [0.0, -100.0])  # +z up = smaller v
    np.testing.assert_allclose(film.film_from_pixel(uv), film_mm, atol=1e-12)
    assert MITSUBA_TO_OPENCV_PX == -0.5


def test_world_transform_is_a_proper_rotation_for_random_attitudes():
    from pipeline.config import StationConfig

    rng = np.random.default_rng(3)
    for _ in range(20):
        st = StationConfig(position_m=(0, 10, 0), rotation_deg=tuple(rng.uniform(-40, 40, 3)))
        m = mitsuba_to_world(st.cam_from_object)
        np.testing.assert_allclose(m.T @ m, np.eye(3), atol=1e-12)
        assert np.linalg.det(m) == pytest.approx(1.0)
        # Mitsuba's forward axis is the camera's viewing direction (-y_c) mapped into the world
        np.testing.assert_allclose(m[:, 2], WORLD_FROM_OBJECT @ -st.cam_from_object[1], atol=1e-12)


def _render(cfg, variant, seed=0, roi=None, station=0):
    renderer = Renderer(cfg, variant=variant)
    exposure = case_exposures(cfg, cfg.cases[0])[station]
    return renderer, exposure, renderer.render(exposure, np.random.SeedSequence(seed), roi=roi)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("rotation_deg", [(0.0, 0.0, 0.0), (0.2, 0.3, 10.0)], ids=["level", "rotated"])
def test_disc_centroid_matches_projection(variant, rotation_deg, tmp_path):
    """Small targets at known points, off-centre principal point, (un)rotated camera: < 0.01 px."""
    cfg = tiny_config(rotation_deg=rotation_deg, spp=256)
    renderer, exposure, res = _render(cfg, variant)
    vis = res.truth["visible"]
    assert vis.sum() >= 4, "the test geometry should show most of its 6 targets"
    uv = np.column_stack([res.truth["u_px"], res.truth["v_px"]])[vis]
    radius_px = 0.1 * 100.0 / 100.0 / 0.01  # r * c / D / pitch
    err = disc_centroids_px(res.image, uv, radius_px) - uv
    print(f"{renderer.variant} {rotation_deg}: worst |centroid - projection| = {np.abs(err).max():.5f} px")
    with dump_on_failure(tmp_path, rendered=res.image):
        assert np.abs(err).max() < 0.01


def test_mitsuba_pixel_centre_is_half_a_pixel_off(tmp_path):
    """Pin Mitsuba's convention with a bare mi.render: its pixel i covers [i, i+1), so a disc's centroid in
    pixel-index coordinates is our OpenCV u (= Mitsuba coordinate - 0.5), not the Mitsuba coordinate."""
    cfg = tiny_config(spp=256)
    renderer = Renderer(cfg)
    exposure = case_exposures(cfg, cfg.cases[0])[0]
    scene, _ = renderer.aim(exposure)
    image = np.array(renderer.mi.render(scene, seed=1, spp=256), dtype=np.float32)[:, :, 0]
    truth = truth_table(renderer.obj, exposure, renderer.layout)
    vis = truth["visible"]
    uv = np.column_stack([truth["u_px"], truth["v_px"]])[vis]
    err = disc_centroids_px(image, uv, 10.0) - uv
    with dump_on_failure(tmp_path, bare_mi_render=image):
        assert np.abs(err).max() < 0.01
        mitsuba_coords = uv - MITSUBA_TO_OPENCV_PX
        assert np.abs(disc_centroids_px(image, uv, 10.0) - mitsuba_coords).min() > 0.49


def test_larger_x_right_larger_z_up():
    cfg = tiny_config(principal_point_mm=(0.0, 0.0))
    _, exposure, res = _render(cfg, "auto")
    t = res.truth
    vis = t["visible"]
    order_x = np.argsort(t["X_m"][vis], kind="stable")
    same_row = t["Z_m"][vis][order_x] == t["Z_m"][vis][order_x][0]
    assert np.all(np.diff(t["u_px"][vis][order_x][same_row]) > 0)
    low, high = t["Z_m"][vis] == 0, t["Z_m"][vis] == 2
    assert t["v_px"][vis][high].max() < t["v_px"][vis][low].min()
    # and the image agrees: the disc of the target at X = 2, Z = 2 is bright where truth puts it
    k = int(np.flatnonzero((t["X_m"] == 2) & (t["Z_m"] == 2))[0])
    assert res.image[int(round(t["v_px"][k])), int(round(t["u_px"][k]))] == 1.0


def test_truth_uses_the_collinearity_projection():
    cfg = tiny_config(rotation_deg=(0.2, 0.3, 10.0))
    renderer, exposure, res = _render(cfg, "auto")
    film = exposure.camera
    film_mm, depth = exposure.project_film_mm(renderer.obj.points_m)
    np.testing.assert_allclose(np.column_stack([res.truth["u_px"], res.truth["v_px"]]), film.pixel_from_film(film_mm))
    np.testing.assert_allclose(res.truth["depth_m"], depth)


def test_occlusion_truth_brackets_mitsuba_ray_casts(paper_case_renderer):
    """Truth's disc occlusion (exact homothety test) against rays cast in the Mitsuba scene: every target whose
    disc, shrunk by 0.5 %, is hit by a nearer surface is flagged, and none is flagged whose disc grown by
    0.5 % is clear. Case 1, station 1: the paper's geometry, where near plates do hide far targets."""
    renderer, cfg = paper_case_renderer
    if renderer.variant == "scalar_rgb":
        pytest.skip("vectorised ray casts need a JIT variant")
    mi = renderer.mi
    exposure = case_exposures(cfg, cfg.cases[0])[0]
    scene, _ = renderer.aim(exposure)
    truth = truth_table(renderer.obj, exposure, renderer.layout)
    occ = truth["disc_occluded"]
    assert 0 < occ.sum() < len(occ), "case 1 should have some, not all, discs hidden"
    centre = exposure.position_m
    t = np.linspace(0, 2 * np.pi, 256, endpoint=False)
    hits = {}
    for scale in (0.995, 1.005):
        rim = renderer.layout.disc_radius_m * scale * np.column_stack([np.cos(t), np.sin(t)])
        pts = np.repeat(renderer.obj.points_m[:, None, :], len(t) + 1, axis=1)
        pts[:, 1:, 0] += rim[:, 0]
        pts[:, 1:, 2] += rim[:, 1]
        d = (pts - centre).reshape(-1, 3)
        dist = np.linalg.norm(d, axis=1)
        dw = (d / dist[:, None]) @ WORLD_FROM_OBJECT.T
        ow = np.repeat(renderer.scenes.world_mm(centre)[None], len(d), axis=0)
        ray = mi.Ray3f(mi.Point3f(*ow.T.astype(np.float32)), mi.Vector3f(*dw.T.astype(np.float32)))
        si = scene.ray_intersect(ray)
        t_hit_mm = np.array(si.t)
        # hit clearly before the target's own plane (its backing sits 1 mm behind it)
        blocked = (t_hit_mm < dist * WORLD_MM_PER_M - 0.5).reshape(len(pts), -1)
        hits[scale] = blocked.any(axis=1)
    assert np.all(occ[hits[0.995]]), np.flatnonzero(hits[0.995] & ~occ)
    assert not np.any(occ & ~hits[1.005]), np.flatnonzero(occ & ~hits[1.005])


@pytest.fixture(scope="module")
def paper_case_renderer():
    from pipeline.config import load_config
    from pipeline.testfield.plates import SCENE_FILE

    cfg = load_config(SCENE_FILE.parent.parent / "configs" / "paper_table1.yaml")
    return Renderer(cfg), cfg


def test_markers_identify_every_visible_target_at_the_smallest_scale(tmp_path):
    """Case 1's smallest scale (plane 1 at 45 m, c = 100 mm, 10 um: 4.5 mm on the object per pixel): every
    visible target's ArUco id is decoded, none wrongly, and the code is not mirrored."""
    import cv2

    cfg = tiny_config(distance_m=45.0, principal_point_mm=(0.0, 0.0), x=(0, 1, 1), z=(0, 0, 2),
                      station_xz=(0.6, 0.0), format_mm=(12.0, 6.0), spp=4)  # fmt: skip
    _, _, res = _render(cfg, "auto")
    img8 = display_png(res.image)
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_1000)
    detector = cv2.aruco.ArucoDetector(dictionary, cv2.aruco.DetectorParameters())
    _corners, ids, _rej = detector.detectMarkers(img8)
    found = set() if ids is None else set(int(i) for i in ids.ravel())
    expected = set(int(i) for i in res.truth["target_id"][res.truth["visible"]])
    with dump_on_failure(tmp_path, smallest_scale=res.image):
        assert len(expected) == 2
        assert found == expected


def test_distortion_round_trip():
    from pipeline.camera.model import distort_film_mm, undistort_film_mm
    from pipeline.config import Distortion

    d = Distortion(k1=3e-7, k2=-3e-11, k3=1e-15, p1=2e-6, p2=-1e-6)  # ~0.2 mm at the P-31 corner
    rng = np.random.default_rng(0)
    x, z = rng.uniform(-58, 58, 1000), rng.uniform(-58, 58, 1000)  # the whole P-31 film, mm
    xd, zd = distort_film_mm(x, z, d)
    assert np.abs(np.hypot(xd - x, zd - z)).max() > 0.05  # a distortion worth several pixels
    xu, zu = undistort_film_mm(xd, zd, d)
    assert np.abs(xu - x).max() < 1e-9 and np.abs(zu - z).max() < 1e-9


def test_distorted_camera_centroids_match_distorted_projection(tmp_path):
    """Brown–Conrady inside the render: centroid vs distorted projection < 0.01 px while the distortion moves
    the targets by up to ~1.5 px. The disc's image is then not exactly symmetric: its centroid moves by about
    r²/8 times the second derivative of the distortion, ~0.002 px here (k1 = 1e-3 mm^-2, r = 0.1 mm)."""
    cfg_data = tiny_config(spp=256, rotation_deg=(0.2, 0.3, 10.0)).model_dump(mode="json")
    cfg_data["cameras"]["tiny"]["distortion"] = {"k1": 1e-3, "p1": 1e-4, "p2": -5e-5}
    from pipeline.config import parse_config

    cfg = parse_config(cfg_data)
    renderer = Renderer(cfg)
    if renderer.variant == "scalar_rgb":
        with pytest.raises(Exception, match="JIT tracer only"):
            renderer.render(case_exposures(cfg, cfg.cases[0])[0], np.random.SeedSequence(0))
        return
    exposure = case_exposures(cfg, cfg.cases[0])[0]
    res = renderer.render(exposure, np.random.SeedSequence(0))
    vis = res.truth["visible"]
    uv = np.column_stack([res.truth["u_px"], res.truth["v_px"]])[vis]
    film = exposure.camera
    film_mm, _ = exposure.project_film_mm(renderer.obj.points_m)
    pinhole = film.pixel_from_film(film_mm)[vis]
    assert np.abs(uv - pinhole).max() > 0.5, "the test needs a distortion that matters"
    err = disc_centroids_px(res.image, uv, 10.0) - uv
    with dump_on_failure(tmp_path, distorted=res.image):
        assert np.abs(err).max() < 0.01


def test_rim_pixels_are_every_partly_covered_disc_pixel_and_take_the_edge_samples():
    """The traced rim pass (rim: traced): every pixel a disc edge crosses (0 < value < 1 near a disc in a plain
    render) is in `disc_rim_pixels`, and tracing them at edge_spp takes the disc centroid error of a 4-spp render
    down by an order of magnitude (net sampler, error ~1/spp)."""
    radius_px = 10.0
    plain_cfg = tiny_config(spp=4, render={"edge_spp": 0, "rim": "traced"})
    renderer, exposure, plain = _render(plain_cfg, "auto", seed=3)
    film = exposure.camera
    rim = disc_rim_pixels(renderer.obj, exposure, renderer.layout)
    vis = plain.truth["visible"]
    uv = np.column_stack([plain.truth["u_px"], plain.truth["v_px"]])[vis]
    vv, uu = np.mgrid[0 : film.height_px, 0 : film.width_px]
    near = np.zeros(film.height_px * film.width_px, dtype=bool)
    for u, v in uv:
        near |= (np.hypot(uu - u, vv - v) < 1.3 * radius_px).ravel()
    partial = np.flatnonzero(near & (plain.image.ravel() > 0) & (plain.image.ravel() < 1))
    assert len(partial) > 100 and np.isin(partial, rim).all()
    assert len(rim) < 0.25 * near.sum()  # the rims only (~8 r px per disc), not the discs (~5 r^2)
    _, _, edged = _render(tiny_config(spp=4, render={"edge_spp": 1024, "rim": "traced"}), "auto", seed=3)
    err_plain = disc_centroids_px(plain.image, uv, radius_px) - uv
    err_edged = disc_centroids_px(edged.image, uv, radius_px) - uv
    assert np.abs(err_edged).max() < 0.1 * np.abs(err_plain).max()
    assert np.abs(err_edged).max() < 0.002


def _convergent_config():
    """A 20 mm camera (c = 4166.67 px: not a whole number) turned by omega, phi and kappa, 10 m from a field of
    75 mm discs, its station off the millimetre grid: nothing in the geometry is exact in float32."""
    cfg = tiny_config(rotation_deg=(12.0, 12.0, 6.0), distance_m=10.409, c_mm=20.0, format_mm=(23.6, 15.6),
                      station_xz=(0.9213, 3.5347), x=(0, 6, 1.5), z=(0, 3, 0.5))  # fmt: skip
    data = cfg.model_dump(mode="json")
    data["cameras"]["tiny"]["pixel_pitch_um"] = 4.8
    data["test_object"]["target_diameter_m"] = 0.15
    from pipeline.config import parse_config

    return parse_config(data)


def test_ray_directions_carry_no_fixed_error():
    """The traced rays, rounded to float32, point where the exact camera says, on average to 5 standard errors
    (< 1e-5 px) in every quarter of the frame. The same formula in float32 misses by ~5e-5 px (asserted too,
    so the test can tell them apart)."""
    from pipeline.imaging.render import tracer

    cfg = _convergent_config()
    renderer = Renderer(cfg)
    if renderer.variant == "scalar_rgb":
        pytest.skip("the float64 ray formula is the JIT tracer's")
    mi = renderer.mi
    exposure = case_exposures(cfg, cfg.cases[0])[0]
    world_from_cam = WORLD_FROM_OBJECT @ np.asarray(exposure.cam_from_object, dtype=float).T
    c_px = exposure.camera.c_px
    assert c_px != round(c_px)
    rng = np.random.default_rng(5)
    xz = rng.uniform(-2400, 2400, (400_000, 2)) * [1.0, 0.66]
    d = tracer.ray_directions(mi, world_from_cam, c_px, mi.Float64(xz[:, 0]), mi.Float64(xz[:, 1]))
    d = np.column_stack([np.array(d.x), np.array(d.y), np.array(d.z)]).astype(float)

    def image_error_px(directions):  # (n, 3) world directions -> (n, 2) film error in px
        cam = directions @ world_from_cam  # cam = world_from_cam^T @ direction, per row
        return np.column_stack([-c_px * cam[:, 0] / cam[:, 1], -c_px * cam[:, 2] / cam[:, 1]]) - xz

    def worst_quarter_mean_se(err):
        out = []
        for sx in (-1, 1):
            for sz in (-1, 1):
                m = (np.sign(xz[:, 0]) == sx) & (np.sign(xz[:, 1]) == sz)
                out.append(np.abs(err[m].mean(0)) / (err[m].std(0) / np.sqrt(m.sum())))
        return np.max(out), [np.abs(err[(np.sign(xz[:, 0]) == sx) & (np.sign(xz[:, 1]) == sz)].mean(0)).max()
                             for sx in (-1, 1) for sz in (-1, 1)]  # fmt: skip

    err = image_error_px(d)
    se_units, means = worst_quarter_mean_se(err)
    print(
        f"per-sample RMS {np.sqrt((err**2).mean()):.2e} px; worst quarter mean {max(means):.2e} px ({se_units:.1f} SE)"
    )
    assert se_units < 5 and max(means) < 1e-5
    r32 = world_from_cam.astype(np.float32)
    xz32 = xz.astype(np.float32)
    cam32 = np.column_stack([xz32[:, 0], np.full(len(xz), -np.float32(c_px), np.float32), xz32[:, 1]])
    d32 = (cam32 @ r32.T).astype(float)
    assert max(worst_quarter_mean_se(image_error_px(d32 / np.linalg.norm(d32, axis=1, keepdims=True)))[1]) > 2e-5


def test_disc_polygons_are_centred_on_their_targets_in_float32():
    """Each disc as rendered (its float32 polygon, read back from the aimed scene) has the target point as its
    centroid to < 1e-5 px in the image and the circle's area to 1e-6, on a geometry where a float32 analytic
    disk would be off by ~1e-4 px (measured here as well)."""
    cfg = _convergent_config()
    renderer = Renderer(cfg)
    exposure = case_exposures(cfg, cfg.cases[0])[0]
    _, params = renderer.aim(exposure)
    scenes = renderer.scenes
    from pipeline.imaging.render.scene import DISC_SIDES

    v = np.array(params["discs.vertex_positions"], dtype=float).reshape(-1, DISC_SIDES + 1, 3)
    centre_mm = scenes.world_mm(renderer.obj.points_m)
    # fan triangles (centre, k, k + 1) in float64 from the float32 vertices: area-weighted centroid
    a, b = v[:, 1:], np.roll(v[:, 1:], -1, axis=1)
    c = v[:, :1]
    area = 0.5 * np.linalg.norm(np.cross(a - c, b - c), axis=2)
    centroid = ((c + a + b) / 3 * area[..., None]).sum(1) / area.sum(1)[:, None]
    r_mm = renderer.layout.disc_radius_m * WORLD_MM_PER_M
    np.testing.assert_allclose(area.sum(1), np.pi * r_mm**2, rtol=1e-6)
    mm_per_px = np.linalg.norm(centre_mm, axis=1) / exposure.camera.c_px  # footprint of a pixel at the disc
    off_px = np.linalg.norm((centroid - centre_mm)[:, [0, 2]], axis=1) / mm_per_px  # in the disc's plane
    print(f"polygon centroid off by {off_px.max():.2e} px at worst")
    assert off_px.max() < 1e-5
    mi = renderer.mi
    disk_off_px = []
    for p, s in zip(centre_mm, mm_per_px):
        m = np.eye(4)
        m[:3, :3] = np.column_stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]) * r_mm
        m[:3, 3] = p
        inv = np.array(mi.ScalarTransform4f(m.tolist()).inverse().matrix, dtype=float)
        effective = -np.linalg.solve(inv[:3, :3], inv[:3, 3])  # where Mitsuba's disk intersection centres it
        disk_off_px.append(np.linalg.norm((effective - p)[[0, 2]]) / s)
    assert max(disk_off_px) > 3e-5
