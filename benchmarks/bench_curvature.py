"""The disc fit's model error from the rim's curvature inside a pixel: prints figures, asserts nothing.

    python benchmarks/bench_curvature.py [--radii 8 15 39 80] [--discs 30]

Noise-free discs whose every pixel is its exact covered area (synthetic.exact_disc_image), at random sub-pixel
phases, fitted with the noise weights of a photon-noise sensor (white 20,000 e-, read noise 10 e-: the barely
covered near-black pixels weigh most), once per number k of sub-pixels per side that the final fit integrates
the edge pixels over (DetectSettings.edge_subpixels; k = 1 is the straight-edge pixel profile). Prints the
centre's RMS error per axis. The same fit as tests/test_detect.py's curvature test, which it imports."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from tests.test_detect import _weighted_final_fit_errors  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radii", type=float, nargs="+", default=[8.0, 15.0, 39.0, 80.0])
    ap.add_argument("--discs", type=int, default=30)
    ap.add_argument("--subpixels", type=int, nargs="+", default=[1, 2, 3, 4])
    args = ap.parse_args()
    print("| radius px | " + " | ".join(f"k = {k}: RMS u / v px" for k in args.subpixels) + " |")
    print("|---|" + "---|" * len(args.subpixels))
    for r in args.radii:
        cells = []
        for k in args.subpixels:
            rms = np.sqrt(np.mean(_weighted_final_fit_errors(r, k, args.discs) ** 2, axis=0))
            cells.append(f"{rms[0]:.1e} / {rms[1]:.1e}")
        print(f"| {r:g} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
