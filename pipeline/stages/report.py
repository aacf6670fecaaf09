"""Report stage of the run: the figures, report.md and the self-contained report.html from the cases' outcomes
and what the detect stage left in the run folder (detections, rejections, the photo). Thin: it reads the files
the figures need and calls the pure figure and Markdown code of pipeline/report/."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .. import runfolder
from ..camera.exposure import case_exposures
from ..config import Config
from ..imaging.render.cache import exposure_name
from ..report import figures
from ..report.adjustment import check_point_figure
from ..report.closed_loop import AGREEMENT, run_markdown
from ..report.detections_overlay import detections_overlay
from ..report.error_ellipses import error_ellipses
from ..report.headline import MODES
from ..report.html import markdown_to_html
from ..report.markdown import verdict_class
from ..report.network import case_network, plan_view
from ..report.orientation import orientation_figure
from ..report.point_errors import normalised_errors, point_covariances_mm2
from ..report.qq import qq_plot
from ..testfield.grid import build_test_object
from .case import CaseOutcome, case_dir
from .observations import observations, read_table

# (file under figures/, caption, HTML id); the ids are the report's contract with its readers and tests
Figure = tuple[str, str, str]


def write_run_report(config: Config, run_dir: Path, outcomes: list[CaseOutcome]) -> None:
    """figures/, report.md and report.html of a finished run."""
    images: dict[str, bytes] = {}
    captions: list[Figure] = []

    def add(name: str, data: bytes | None, caption: str, element_id: str) -> None:
        if data is not None:
            images[name] = data
            captions.append((name, caption, element_id))

    ok = [o for o in outcomes if o.ok and o.adjustment is None]  # the stereo cases
    obj = build_test_object(config.test_object)
    index = {c.name: i for i, c in enumerate(config.cases)}
    if ok:
        nets = [case_network(o.name, case_exposures(config, config.cases[index[o.name]]), obj.points_m,
                             np.isin(np.arange(len(obj.points_m)), o.modes["image"].ids)) for o in ok]  # fmt: skip
        add(
            "plan_view.png",
            plan_view(nets),
            "The network seen from above: stations, viewing directions, covered "
            "width, the targets and the rays to the measured ones; B, D, B/D and intersection angles",
            "fig-plan-view",
        )
        first = ok[0]
        add("detections.png", _detections(config, run_dir, index[first.name]), f"Detections over the photo of case "
            f"{first.name}, {exposure_name(0)} (downsampled): detected centres with their ids, rejections marked",
            "fig-detections")  # fmt: skip
    for mode in MODES:
        rs = [o for o in ok if mode in o.modes]
        if rs:
            v = [o.modes[mode].verdict for o in rs]
            add(f"ratio_{mode}.png", figures.ratio_plot([o.name for o in rs], np.array([x.ratio for x in v]),
                                                        np.array([x.lo for x in v]), np.array([x.hi for x in v]),
                                                        f"{mode} mode: measured / covariance prediction",
                                                        band=(1 - AGREEMENT, 1 + AGREEMENT)),
                f"Measured / predicted per case, {mode} mode, with the 95 % interval under the prediction and the "
                f"±{AGREEMENT:.0%} agreement band", f"fig-ratio-{mode}")  # fmt: skip
    if ok:
        cov = {o.name: _point_covariances(config, run_dir, index[o.name], obj, o) for o in ok}
        normalised = {f"{mode} mode": np.concatenate([normalised_errors(o.modes[mode].errors_mm, cov[o.name][mode])
                                                      for o in ok]) for mode in MODES}  # fmt: skip
        add("qq.png", qq_plot(normalised, "Normalised errors (measured / predicted σ per point and axis), all cases, "
            "first repetition"), "QQ plot of the normalised errors against the standard normal, with the 95 % band",
            "fig-qq")  # fmt: skip
        o = max(ok, key=lambda x: x.modes["image"].n_points)
        m = o.modes["image"]
        add("error_ellipses.png", error_ellipses(obj.points_m[m.ids], m.errors_mm, cov[o.name]["image"],
                                                 obj.plane[m.ids], config.test_object.planes_y_m,
                                                 f"case {o.name}, image mode"),
            f"Per-point predicted 95 % error ellipses against the measured errors, case {o.name} (image mode)",
            "fig-error-ellipses")  # fmt: skip
        add("error_vectors.png", figures.error_vectors(obj.points_m[m.ids], m.errors_mm, obj.plane[m.ids],
                                                       config.test_object.planes_y_m, f"case {o.name}, image mode"),
            f"Triangulation errors over the planes, case {o.name} (image mode)", "fig-error-vectors")  # fmt: skip
        res = np.concatenate([x.residuals_um for x in ok])
        sig = float(np.sqrt(np.mean(res**2))) if res.size else 1.0
        add(
            "image_residuals.png",
            figures.residual_histogram(res, sig, "image residuals, all cases"),
            "Histogram of image residuals (detected − true), all cases",
            "fig-image-residuals",
        )
    for o in ok:
        if o.orientation is not None:
            add(f"orientation_case_{o.name}.png", orientation_figure(o.orientation, f"case {o.name}"),
                f"Orientation from the photos, case {o.name}: Hallert's predicted m over the model beside the "
                "measured check-point errors (docs/orientation.md)", f"fig-orientation-{o.name}")  # fmt: skip
    for o in outcomes:
        if o.ok and o.adjustment is not None:
            add(f"adjustment_case_{o.name}.png", check_point_figure(o.adjustment.points, config.test_object.planes_y_m,
                                                                    f"case {o.name}, bundle, image mode"),
                f"Check-point errors of the bundle, case {o.name} (image mode; docs/adjustment.md)",
                f"fig-adjustment-{o.name}")  # fmt: skip
    for name, data in images.items():
        runfolder.write_bytes(run_dir / runfolder.FIGURES_DIR / name, data)
    md = run_markdown(config, outcomes, captions)
    runfolder.write_text(run_dir / runfolder.REPORT_MD, md)
    page = markdown_to_html(md, images, f"{config.name}: report", classify=verdict_class)
    runfolder.write_text(run_dir / runfolder.REPORT_HTML, page)


def _point_covariances(config: Config, run_dir: Path, ci: int, obj, outcome: CaseOutcome) -> dict[str, np.ndarray]:
    """mode -> (N, 3, 3) mm² predicted covariance of each point the mode triangulated (its first repetition):
    image mode at the detector's own film covariances (the first repetition's detections.csv of both photos),
    comparator mode at its σ."""
    exposures = case_exposures(config, config.cases[ci])
    folder = case_dir(run_dir, config, ci)
    out = {}
    for mode in MODES:
        m = outcome.modes[mode]
        film_cov = None
        if mode == "image" and m.weighted:
            ids, _, cov = observations([read_table(folder / exposure_name(e) / runfolder.DETECTIONS_CSV)
                                        for e in range(2)])  # fmt: skip
            row = {int(t): k for k, t in enumerate(ids)}
            film_cov = cov[[row[int(t)] for t in m.ids]]
        out[mode] = point_covariances_mm2(exposures, obj.points_m[m.ids], film_cov, m.sigma_image_um * 1e-3)
    return out


def _detections(config: Config, run_dir: Path, ci: int) -> bytes | None:
    """The detections figure of the case's first photo, None when its image.png is missing (a render without a
    preview) or unreadable."""
    folder = case_dir(run_dir, config, ci) / exposure_name(0)
    image = cv2.imread(str(folder / runfolder.IMAGE_PNG), cv2.IMREAD_GRAYSCALE)
    if image is None:
        return None
    det = runfolder.read_csv(folder / runfolder.DETECTIONS_CSV)
    rej = runfolder.read_csv(folder / runfolder.REJECTIONS_CSV)
    det_uv = np.array([[float(r["u_px"]), float(r["v_px"])] for r in det]).reshape(-1, 2)
    # a candidate rejected before it had a centre has no position to mark
    rej_uv = np.array([[float(r["u_px"]), float(r["v_px"])] for r in rej if r["u_px"] and r["v_px"]]).reshape(-1, 2)
    ids = np.array([int(r["target_id"]) for r in det], dtype=int)
    return detections_overlay(image, det_uv, ids, rej_uv, f"case {config.cases[ci].name}, {exposure_name(0)}")
