"""A screenshot of a run's report.html in headless Chromium, for the docs (docs/report.png).

    .venv/bin/python benchmarks/report_screenshot.py RUN_FOLDER [--out docs/report.png] [--height 2600]

RUN_FOLDER: a finished `python -m pipeline run` folder (e.g. of configs/quick.yaml). The page is shot at 1600 px
wide; the PNG is stored with a 256-colour palette, and shrunk (box filter) until it is under --max-kb, so
that the docs stay small.
"""

from __future__ import annotations

import argparse
import io
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from PIL import Image

from pipeline import runfolder

WIDTH_PX = 1600
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--hide-scrollbars"]  # fmt: skip


def screenshot(page: Path, out: Path, height_px: int, max_kb: int) -> tuple[int, int, int]:
    """Shoot `page` at WIDTH_PX x height_px into `out` (PNG under max_kb); returns (width, height, bytes)."""
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        raise SystemExit("chromium not found: scripts/setup.sh installs Debian's chromium package (as root)")
    with tempfile.TemporaryDirectory() as tmp:
        shot = Path(tmp) / "shot.png"
        cmd = [browser, *FLAGS, f"--user-data-dir={Path(tmp) / 'profile'}", f"--window-size={WIDTH_PX},{height_px}",
               f"--screenshot={shot}", page.resolve().as_uri()]  # fmt: skip
        subprocess.run(cmd, capture_output=True, timeout=120, check=True)
        if not shot.is_file():
            raise SystemExit(f"chromium wrote no screenshot of {page}")
        image = Image.open(shot).convert("RGB")
    while True:
        # a page is text, tables and plots in few colours: a 256-colour palette keeps it legible at a third of
        # the bytes of full RGB
        buf = io.BytesIO()
        image.quantize(colors=256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE).save(
            buf, format="PNG", optimize=True
        )
        if buf.tell() <= max_kb * 1024 or image.width < 400:
            break
        image = image.resize((int(image.width * 0.85), int(image.height * 0.85)), Image.Resampling.BOX)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(buf.getvalue())
    return image.width, image.height, buf.tell()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("run", type=Path, help="a finished run folder holding report.html")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "docs" / "report.png")
    ap.add_argument("--height", type=int, default=2600, help="page height shot, px (the top of the report)")
    ap.add_argument("--max-kb", type=int, default=400)
    args = ap.parse_args(argv)
    page = args.run / runfolder.REPORT_HTML
    if not page.is_file():
        print(f"{page}: expected the report of a finished run, found no file", file=sys.stderr)
        return 2
    w, h, n = screenshot(page, args.out, args.height, args.max_kb)
    print(f"wrote {args.out}: {w} x {h} px, {n / 1024:.0f} KiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
