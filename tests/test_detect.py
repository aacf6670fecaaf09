"""Detect stage on analytic images with known centres (pipeline/synthetic.py), and its file boundary.

Tolerances are stated per test; images are small (≤ 0.5 MP) so the whole file runs in well under a minute.
"""

import math
import struct
import zlib

import numpy as np
import pytest

from pipeline.camera.model import CameraModel
from pipeline.config import TestObjectConfig as _TestObjectConfig
from pipeline.detect import bound, conics, disc_fit, markers
from pipeline.detect.detector import detect_image
from pipeline.detect.images import load_image, tone_map_u8
from pipeline.detect.markers import decode_markers
from pipeline.detect.settings import DetectSettings
from pipeline.detect.table import read_truth
from pipeline.errors import DetectError
from pipeline.imaging import synthetic
from pipeline.testfield.plates import plate_layout

C_PX = 10_000.0  # principal distance of the P-31 at 10 µm pixels
PITCH_MM = 0.01


def _camera(c_px: float, cx_px: float, cy_px: float, shape: tuple[int, int]) -> CameraModel:
    """A distortion-free camera of principal distance c_px and principal point (cx_px, cy_px) in OpenCV pixels
    for images of `shape` (H, W), at 10 um pixels."""
    h, w = shape
    pp_mm = ((cx_px - (w - 1) / 2) * PITCH_MM, ((h - 1) / 2 - cy_px) * PITCH_MM)
    return CameraModel(principal_distance_mm=c_px * PITCH_MM, pixel_pitch_mm=PITCH_MM, width_px=w, height_px=h,
                       principal_point_mm=pp_mm)  # fmt: skip


@pytest.fixture(scope="module")
def layout():
    return plate_layout(_TestObjectConfig())


def _grid(layout, radius_px, seed, n=12, columns=4, blur=0.7, noise=0.0):
    rng = np.random.default_rng(seed)
    shape, plates = synthetic.grid_of_plates(
        layout, list(range(100, 100 + n)), radius_px / layout.disc_radius_m, columns, rng
    )
    image = synthetic.synthetic_image(shape, layout, plates, blur_sigma_px=blur, noise_sigma=noise, rng=rng)
    return image, plates, _camera(C_PX, shape[1] / 2, shape[0] / 2, shape)


def _errors(result, plates):
    truth = {p.marker_id: p.centre_px for p in plates}
    return np.array([[d.u_px - truth[d.target_id][0], d.v_px - truth[d.target_id][1]] for d in result.detections])


def test_marker_corner_order_matches_the_texture(layout):
    # ArUco returns top-left, top-right, bottom-right, bottom-left of the printed marker (row 0 at +b)
    image, _plates, cam = _grid(layout, 22.0, 0, n=4)
    res = detect_image(image, layout, 600, camera=cam)
    assert sorted(d.target_id for d in res.detections) == [100, 101, 102, 103]


@pytest.mark.parametrize("radius_px, blur", [(22.0, 0.0), (22.0, 0.7), (60.0, 1.2)])
def test_noise_free_centres_are_unbiased(layout, radius_px, blur):
    image, plates, cam = _grid(layout, radius_px, 1, blur=blur)
    res = detect_image(image, layout, 600, camera=cam)
    assert len(res.detections) == len(plates), [r.reason for r in res.rejections]
    err = _errors(res, plates)
    # done-when: |mean| <= 0.01 px and RMS <= 0.02 px per axis (measured ~0.001 and ~0.003)
    assert np.abs(err.mean(axis=0)).max() <= 0.01
    assert np.sqrt((err**2).mean(axis=0)).max() <= 0.02


def test_noisy_centres_reach_the_cramer_rao_bound_and_the_covariance_is_honest(layout):
    sigma_n, blur, rho = 0.03, 0.7, 22.0
    errs, sig = [], []
    for seed in range(3):
        image, plates, cam = _grid(layout, rho, 10 + seed, blur=blur, noise=sigma_n)
        res = detect_image(image, layout, 600, camera=cam)
        assert len(res.detections) == len(plates)
        errs.append(_errors(res, plates))
        sig += [np.sqrt(np.diag(d.cov_px2)) for d in res.detections]
    err = np.concatenate(errs)
    crlb = bound.crlb_disc_px(rho, 0.0, 1.0, blur, lambda mu: np.full_like(mu, sigma_n**2))
    rms = np.sqrt((err**2).mean(axis=0))
    # 72 samples per axis: the RMS has ~8 % relative standard error; 1.5x is the done-when line
    assert rms.max() <= 1.5 * crlb, (rms, crlb)
    # the fit's own sigma agrees with the bound to 15 % (it is the same Fisher information)
    assert np.mean(sig) == pytest.approx(crlb, rel=0.15)


def test_disc_model_jacobian_is_the_derivative_of_the_model():
    rng = np.random.default_rng(3)
    vv, uu = np.mgrid[10:90, 10:90]
    for _ in range(4):
        p = np.array([50.3, 47.8, 20 + rng.normal(), 2 * rng.normal(), 18 + rng.normal(), 0.1, 0.8,
                      0.05 + abs(rng.normal())])  # fmt: skip
        u, v = uu.ravel().astype(float), vv.ravel().astype(float)
        keep = np.abs(disc_fit.edge_distance_px(p, u, v)[0]) < 5
        u, v = u[keep], v[keep]
        f, jac = disc_fit.disc_model_jacobian(p, u, v)
        np.testing.assert_allclose(f, disc_fit.disc_model(p, u, v), atol=1e-14)
        for k in range(8):
            h = 1e-5 * max(1.0, abs(p[k]))
            dp = np.zeros(8)
            dp[k] = h
            numeric = (disc_fit.disc_model(p + dp, u, v) - disc_fit.disc_model(p - dp, u, v)) / (2 * h)
            # central differences are good to ~1e-6 of the column's scale here (truncation and rounding)
            assert np.abs(jac[:, k] - numeric).max() <= 1e-5 * np.abs(numeric).max(), k


def test_weighted_fit_reaches_the_bound_under_photon_noise(layout):
    """The default sensor's variance grows 200x from black to white: an unweighted fit loses 10-30 % in RMS
    (measured 1.30 x CRLB on 400 discs, 1.25 on the 120 here), the fit weighted by the variance it estimates
    from its residuals gets 1.06-1.09; both see the same images, so the comparison is paired."""
    import dataclasses

    from pipeline.config import SensorConfig
    from pipeline.imaging.sensor import apply_sensor, noise_model

    sensor = SensorConfig()
    rho = 22.0
    crlb = bound.crlb_disc_px(rho, 0.0, 1.0, 0.0, noise_model(sensor)[1])
    rng = np.random.default_rng(11)
    size = 84
    errs = {False: [], True: []}
    sig = []
    for _ in range(120):
        c = np.array([size / 2, size / 2]) + rng.uniform(-0.5, 0.5, 2)
        plate = synthetic.PlateInstance(0, synthetic.fronto_parallel(tuple(c), rho / layout.disc_radius_m))
        image = apply_sensor(synthetic.synthetic_image((size, size), layout, [plate], fine=64), sensor, rng)
        for weighted in (False, True):
            settings = dataclasses.replace(DetectSettings(), weighted=weighted)
            fit = disc_fit.fit_disc(image.astype(np.float64), c + 0.2, np.eye(2) * rho, settings, 4.0, 0.0, 1.0)
            errs[weighted].append(fit.centre_px - c)
            if weighted:
                sig.append(np.sqrt(np.diag(fit.cov_px2)))
    rms = {w: float(np.sqrt(np.mean(np.square(e)))) for w, e in errs.items()}
    # 240 values: the RMS has ~4.6 % relative standard error (1.25 is 3.5 of them above 1.09)
    assert rms[True] <= 1.25 * crlb, (rms, crlb)
    assert rms[True] < rms[False], rms
    # the reported covariance (sandwich on the weighted residuals) describes the weighted fit's error
    assert float(np.sqrt(np.mean(np.square(sig)))) == pytest.approx(rms[True], rel=0.2)


def test_exact_crlb_agrees_with_an_independent_rim_integral():
    """crlb_disc_cov_px2 (pixel sums of disc_model's Fisher information, all eight parameters) against the
    rim integral of the pixel box ⊗ Gaussian (position only), for circles and tilted ellipses with and
    without blur: within 0.5 % (measured 0.02-0.22 %). The Gaussian stand-in for box ⊗ blur it replaces was
    2-7 % off."""
    var = lambda mu: np.full_like(np.asarray(mu, dtype=float), 0.02**2)  # noqa: E731
    centre = np.array([0.123, 0.377])
    for a, b, angle, blur in ((22, 22, 0.0, 0.0), (22, 22, 0.0, 0.7), (22, 15.5, 0.4, 0.7), (40, 20, 1.0, 0.0),
                              (10, 10, 0.0, 0.7), (60, 60, 0.0, 1.5)):  # fmt: skip
        rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
        m = rot @ np.diag([a, b]) @ rot.T
        exact = bound.crlb_disc_cov_px2(centre, m, 0.0, 1.0, blur, var)
        ref = bound.crlb_edge_integral_cov_px2(centre, (a, b), angle, blur, 0.02)
        np.testing.assert_allclose(np.sqrt(np.diag(exact)), np.sqrt(np.diag(ref)), rtol=5e-3)
    # the default sensor (no blur, photon noise) at rho = 22 px: the exact bound is below the Gaussian stand-in's
    from pipeline.config import SensorConfig
    from pipeline.imaging.sensor import noise_model

    blur, variance = noise_model(SensorConfig())
    assert bound.crlb_disc_px(22.0, 0.0, 1.0, blur, variance) == pytest.approx(0.000462, rel=0.01)


@pytest.mark.parametrize("axis", ["vertical", "horizontal"])
@pytest.mark.parametrize("tilt_deg", [40.0, -25.0])
def test_eccentricity_of_a_tilted_target_is_corrected(layout, axis, tilt_deg):
    rho, c_px = 150.0, 3000.0
    shape = (int(rho * 3 + 60), int(rho * 7 + 60))
    centre = (rho * 1.5 + 20.3, shape[0] / 2 + 0.37)
    plate = synthetic.PlateInstance(7, synthetic.tilted(centre, rho / layout.disc_radius_m, c_px, tilt_deg, axis))
    image = synthetic.synthetic_image(shape, layout, [plate], blur_sigma_px=0.7)
    cam = _camera(c_px, centre[0], centre[1], shape)
    before = detect_image(image, layout, 600, camera=cam, eccentricity="none").detections[0]
    after = detect_image(image, layout, 600, camera=cam).detections[0]
    e_before = np.hypot(before.u_px - plate.centre_px[0], before.v_px - plate.centre_px[1])
    e_after = np.hypot(after.u_px - plate.centre_px[0], after.v_px - plate.centre_px[1])
    predicted = rho**2 * abs(math.sin(math.radians(2 * tilt_deg))) / (2 * c_px)  # DESIGN.md's approximation
    assert e_before == pytest.approx(predicted, rel=0.1)  # 3.7 px at 40°, 2.9 px at 25°
    assert e_after <= 0.01


def test_fronto_parallel_target_gets_no_correction(layout):
    image, _plates, cam = _grid(layout, 40.0, 3, noise=0.02)
    res = detect_image(image, layout, 600, camera=cam)
    ecc = np.array([[d.quality["ecc_u_px"], d.quality["ecc_v_px"]] for d in res.detections])
    assert np.abs(ecc).max() <= 0.005  # an insignificant ellipticity is not turned into a tilt


def test_occluded_partial_and_foreign_targets_are_rejected_with_reasons(layout):
    rho = 22.0  # the smallest targets of the paper config (module 6.6 px)
    k = rho / layout.disc_radius_m
    d = 2 * layout.disc_radius_m
    shape = (200, 700)
    plates = [
        synthetic.PlateInstance(5, synthetic.fronto_parallel((80.2, 50.4), k)),  # clean
        synthetic.PlateInstance(6, synthetic.fronto_parallel((330.6, 50.3), k)),  # occluded below
        # a nearer plate whose backing covers the left part of id 6's disc (drawn after: on top)
        synthetic.PlateInstance(8, synthetic.fronto_parallel((330.6 - 2.4 * d * k, 50.3 + 0.55 * d * k), k)),
        synthetic.PlateInstance(9, synthetic.fronto_parallel((6.0, 150.0), k)),  # disc cut by the image edge
        synthetic.PlateInstance(700, synthetic.fronto_parallel((500.0, 150.0), k)),  # not a test-object id
    ]
    image = synthetic.synthetic_image(shape, layout, plates, blur_sigma_px=0.7, noise_sigma=0.01)
    res = detect_image(image, layout, 600)
    ids = {d.target_id for d in res.detections}
    reasons = {r.target_id: r.reason for r in res.rejections}
    assert 5 in ids and 6 not in ids and 9 not in ids and 700 not in ids
    assert "residual" in reasons[6] or "contrast" in reasons[6] or "radius" in reasons[6]
    assert "outside" in reasons[700]
    # id 9's marker lies 0.285 m x 220 px/m = 63 px right of its disc, well inside the image: it is decoded, and the
    # disc window that reaches past the left edge is refused
    assert "inside the image" in reasons[9]


def test_duplicate_ids_are_ambiguous(layout):
    k = 25.0 / layout.disc_radius_m
    plates = [synthetic.PlateInstance(3, synthetic.fronto_parallel((100.0, 70.0), k)),
              synthetic.PlateInstance(3, synthetic.fronto_parallel((430.0, 70.0), k))]  # fmt: skip
    image = synthetic.synthetic_image((150, 650), layout, plates, blur_sigma_px=0.7)
    res = detect_image(image, layout, 600)
    assert res.detections == []
    assert all("ambiguous" in r.reason for r in res.rejections) and len(res.rejections) == 2


def test_empty_image_gives_no_detection(layout):
    res = detect_image(np.zeros((300, 400), np.float32), layout, 600)
    assert res.detections == [] and res.rejections == []


def test_scaled_exposure_and_8_bit_images_measure_alike(layout, tmp_path):
    import cv2

    image, plates, cam = _grid(layout, 30.0, 4, n=4)
    for name, data in (
        ("dim.tif", (image * 0.2 * 65535).astype(np.uint16)),
        ("img.png", (image * 255).round().astype(np.uint8)),
    ):
        cv2.imwrite(str(tmp_path / name), data)
        loaded = load_image(tmp_path / name)
        res = detect_image(loaded, layout, 600, camera=cam)
        assert len(res.detections) == 4
        assert np.abs(_errors(res, plates)).max() <= 0.02  # 8-bit quantisation costs < 0.02 px


def test_exr_round_trip(layout, tmp_path):
    import OpenEXR

    image, _plates, _cam = _grid(layout, 22.0, 5, n=4)
    path = tmp_path / "image.exr"
    with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, {"Y": image}) as f:
        f.write(str(path))
    assert np.array_equal(load_image(path), image)


def test_bad_files_fail_with_a_clear_message(tmp_path):
    with pytest.raises(DetectError, match="found nothing there"):
        load_image(tmp_path / "missing.exr")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(DetectError, match="empty file"):
        load_image(tmp_path / "empty.png")
    (tmp_path / "corrupt.exr").write_bytes(b"\x76\x2f\x31\x01" + b"garbage" * 10)
    with pytest.raises(DetectError, match="readable OpenEXR"):
        load_image(tmp_path / "corrupt.exr")
    (tmp_path / "corrupt.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 10)
    with pytest.raises(DetectError, match="cannot decode"):
        load_image(tmp_path / "corrupt.png")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(DetectError, match="expected an image with suffix"):
        load_image(tmp_path / "notes.txt")

    # a 300-byte PNG whose header claims 200,000 x 200,000 px: OpenCV refuses it, and so do we, without a traceback
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = chunk(b"IHDR", struct.pack(">IIBBBBB", 200_000, 200_000, 8, 0, 0, 0, 0))
    (tmp_path / "bomb.png").write_bytes(b"\x89PNG\r\n\x1a\n" + header + chunk(b"IDAT", zlib.compress(bytes(999))))
    with pytest.raises(DetectError, match=r"expected a PNG image OpenCV can read, found it refused.*fix:"):
        load_image(tmp_path / "bomb.png")


def test_a_truth_table_that_is_not_numeric_is_refused(tmp_path):
    path = tmp_path / "truth.csv"
    path.write_text("target_id,u_px,v_px,visible\n1,2.5,3.5,1\n2,,,0\nabc,2,3,1\n")
    with pytest.raises(DetectError, match=r"expected numbers in column target_id, found 'abc'; fix:"):
        read_truth(path)
    path.write_text("target_id,u_px,v_px,visible\n1,2.5,3.5,1\n2,,,0\n")
    assert np.isnan(read_truth(path)["u_px"][1])  # a target outside the image has no pixel position


def test_wrong_array_shape_is_refused(layout):
    with pytest.raises(DetectError, match=r"expected a single-channel \(H, W\) array"):
        detect_image(np.zeros((10, 10, 3)), layout, 600)


def test_circle_normals_match_a_known_pose():
    k = _camera(3000.0, 200.0, 400.0, (800, 400)).k_matrix
    h = k @ np.column_stack([[np.cos(0.5), 0, np.sin(0.5)], [0, -1, 0], [0.3, -0.1, 5.0]])
    normals = conics.circle_normals(conics.circle_image_conic(h, 0.1), k)
    n_true = np.cross(h[:, 0] @ np.linalg.inv(k).T, h[:, 1] @ np.linalg.inv(k).T)
    n_true /= np.linalg.norm(n_true)
    assert np.abs(normals @ n_true).max() == pytest.approx(1.0, abs=1e-9)


def test_occlusion_truth_flags_the_far_plane_not_the_near_one(paper_config):
    # the detector's figures depend on truth.csv's visible flag: a plate on the nearest plane (Y = 3, facing
    # stations at Y = 45) cannot be hidden; targets on the farthest plane (Y = 0) are hidden behind nearer plates
    from pipeline.testfield.grid import build_test_object
    from pipeline.testfield.visibility import occlusion

    obj = build_test_object(paper_config.test_object)
    layout = plate_layout(paper_config.test_object)
    disc, marker = occlusion(np.array([-1.0, 45.0, 2.0]), obj.points_m, obj.plane, obj.planes_y_m, layout)
    assert not (disc | marker)[obj.plane == 2].any()
    assert (disc | marker)[obj.plane == 0].any()


@pytest.mark.parametrize("offset_px, scale", [((4.3, 3.5), 1.09), ((-2.0, 5.0), 0.93)])
def test_fit_from_a_poor_prediction_places_its_band_on_the_fitted_edge(layout, offset_px, scale):
    # a partly hidden marker gave a homography whose disc ellipse was 5.5 px off and 9 % too large in the paper
    # renders; the band placed there biased the centre by 0.2 px until it was re-placed on the fitted edge
    rho = 43.4
    plate = synthetic.PlateInstance(7, synthetic.fronto_parallel((150.3, 150.7), rho / layout.disc_radius_m))
    clean = synthetic.synthetic_image((300, 300), layout, [plate]).astype(np.float32)
    settings = DetectSettings()
    diff = []
    for seed in range(6):
        image = clean + 0.03 * np.random.default_rng(seed).standard_normal(clean.shape).astype(np.float32)
        args = dict(outer_limit_px=17.0, background0=0.0, contrast0=1.0)
        poor = disc_fit.fit_disc(image, plate.centre_px + np.array(offset_px), np.eye(2) * rho * scale, settings,
                                 **args)  # fmt: skip
        good = disc_fit.fit_disc(image, plate.centre_px + 0.1, np.eye(2) * rho, settings, **args)
        diff.append(poor.centre_px - good.centre_px)
    # the same band as from a good prediction, hence the same estimate (before the fix: 0.01-0.02 px apart,
    # against a centre error of 0.003 px at this noise)
    assert np.abs(diff).max() <= 0.001


@pytest.mark.parametrize("module_px", [6.0, 12.0])
def test_a_marker_decodes_exactly_when_its_square_is_inside_the_image(layout, module_px):
    """The rule testfield/visibility.py predicts with: the marker square (black border included) inside the image
    decodes, whatever is left of its white quiet ring (0.5 px in: decoded; 0.5 px out: not), at the right edge and
    at the bottom edge with the ring cut. Unpadded, OpenCV's ArUco missed markers whose ring came within ~7 px of
    the border (detect/markers.py)."""
    px_per_m = module_px / layout.module_m
    border = layout.quiet_zone_modules * layout.module_m
    h, w = 300, 400
    for inside_px, decodes in ((0.5, True), (3.0, True), (-0.5, False), (-3.0, False)):
        right = (w - 1 - inside_px) - (layout.quiet_max_m[0] - border) * px_per_m
        bottom = (h - 1 - inside_px) + (layout.quiet_min_m[1] + border) * px_per_m
        for centre in ((right, 150.2), (100.3, bottom)):
            plate = synthetic.PlateInstance(3, synthetic.fronto_parallel(centre, px_per_m))
            u8, _, _ = tone_map_u8(synthetic.synthetic_image((h, w), layout, [plate]))
            _, ids = decode_markers(u8, layout, DetectSettings())
            assert (ids == [3]) is decodes, f"marker square {inside_px} px inside, centre {centre}"


def test_three_corners_still_predict_the_disc_when_one_corner_is_moved(layout):
    """A nearer plate reaching into the quiet ring can move one ArUco corner by a few pixels (paper cases 6-9):
    the homography's disc is then off, but the disc that the other three corners predict is not. With exact
    corners every three-corner prediction is the disc itself (fronto-parallel: affine is exact)."""
    px_per_m = 400.0
    h = synthetic.fronto_parallel((250.3, 180.7), px_per_m)
    corners = markers.apply_h(h, markers.marker_corners_plate_m(layout))
    centre, m = conics.ellipse_from_conic(conics.circle_image_conic(h, layout.disc_radius_m))
    for c, mm in markers.leave_one_out_discs(corners, layout):
        assert np.allclose(c, centre, atol=1e-9) and np.allclose(mm, m, atol=1e-9)
    moved = corners.copy()
    moved[1] += (-2.5, -3.5)  # top-right, as measured on paper case 6
    c_h, _ = conics.ellipse_from_conic(conics.circle_image_conic(markers.homography_image_from_plate(moved, layout),
                                                                 layout.disc_radius_m))  # fmt: skip
    assert np.hypot(*(c_h - centre)) > 1.0  # the homography's disc moves
    c_3, m_3 = markers.leave_one_out_discs(moved, layout)[1]  # the moved corner left out
    assert np.allclose(c_3, centre, atol=1e-9) and np.allclose(m_3, m, atol=1e-9)


def _weighted_final_fit_errors(radius_px: float, subpixels: int, n: int = 12) -> np.ndarray:
    """Centre errors (n, 2) px of the disc fit on exact-coverage discs (no noise) at random sub-pixel phases,
    weighted as under a photon-noise sensor (white 20,000 e-, read noise 10 e-): the near-black pixels the rim
    barely covers carry the most weight, and those are where a straight-edge model errs most."""
    rng = np.random.default_rng(11)
    size = int(2 * radius_px + 24)
    settings = DetectSettings(edge_subpixels=subpixels, weighted=False)
    out = []
    for _ in range(n):
        centre = size / 2 + rng.uniform(-0.5, 0.5, 2)
        image = synthetic.exact_disc_image((size, size), tuple(centre), radius_px)
        fit = disc_fit.fit_disc(image, centre + [0.1, -0.1], np.eye(2) * radius_px * 1.01, settings, 8.0, 0.0, 1.0)
        weight = 1.0 / np.sqrt(np.clip(fit.band.val, 0, None) / 20000 + 2.6e-7)
        res = disc_fit._lm(disc_fit._CachedModel(fit.band, weight, 0.0, subpixels), fit.params[:7])
        assert res.success
        out.append(res.x[:2] - centre)
    return np.array(out)


@pytest.mark.parametrize("radius_px", [15.0, 39.0])
def test_the_final_fit_follows_the_rims_curvature_inside_the_pixels(radius_px):
    """The straight-edge pixel profile leaves a phase-dependent centre error: measured 1.5-2.2e-4 px RMS at 15 px
    and 3-4.6e-5 px at 39 px under sensor weights, 0.1-0.5 of a centre sigma at high signal. The final fit on
    3 x 3 sub-pixels of the edge pixels leaves 3-8e-6 px (benchmarks/bench_curvature.py)."""
    straight = np.sqrt(np.mean(_weighted_final_fit_errors(radius_px, 1) ** 2))
    curved = np.sqrt(np.mean(_weighted_final_fit_errors(radius_px, 3) ** 2))
    assert straight > 2e-5 and curved < 1.5e-5 and curved < straight / 4, (straight, curved)
