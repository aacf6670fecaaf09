"""Detector tuning: one frozen record of every threshold, with the measured reason for each default."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DetectSettings:
    """Detector tuning; defaults are the measured choices of docs/detect.md.

    min_marker_side_px: the smallest marker (black square, border included) to look for; sets ArUco's
    minMarkerPerimeterRate, whose default (0.03 of the image size) would reject the 47-px markers of an
    11700-px image. annulus_px: half width of the pixel band fitted around the predicted disc edge (grown to
    3.5 edge widths for blurred images). The rejection thresholds are relative to the image's own noise and to
    the marker's contrast, so they hold for any exposure level.
    """

    min_marker_side_px: float = 16.0
    annulus_px: float = 4.0
    reselect_px: float = 1.5  # refit on a band placed on the fitted edge when it lies this far (px) from the predicted
    corner_refine: str = "subpix"  # ArUco corner refinement: "subpix" or "none"
    max_radius_error: float = 0.10  # |fitted / predicted radius - 1|
    max_centre_shift: float = 0.15  # |fitted - predicted centre| in units of the predicted radius (plus 1.5 px)
    contrast_range: tuple[float, float] = (0.7, 1.4)  # disc contrast / marker contrast
    max_residual_ratio: float = 2.5  # fit residual RMS / the image's median fit residual ...
    residual_floor: float = 0.03  # ... or this fraction of the contrast, whichever is larger (model error)
    max_sector_ratio: float = 3.0  # the same for the worst of 16 angular sectors (occlusion, partial disc)
    sectors: int = 16
    eccentricity_tolerance_px: float = 0.001  # a tilt whose correction would be below this is not corrected
    weighted: bool = True  # refit with each pixel weighted by its noise variance, estimated from the residuals
    # the weighted refit holds the image's median edge width when its discs' widths spread by at most this (px);
    # a lens whose blur changes across the frame more than this keeps one width per disc
    pooled_edge_spread_px: float = 0.1
    # a disc's final fit integrates the pixels its edge crosses as k x k sub-pixels, so that the model follows the
    # rim's curvature inside them (disc_fit._edge_pixels): 1 is the straight-edge model
    edge_subpixels: int = 3

    @property
    def edge_margin_px(self) -> float:
        """How far inside the image a disc rim must stay for its fitting window (band + 1 px + rounding)."""
        return self.annulus_px + 2.0


DEFAULT_SETTINGS = DetectSettings()
