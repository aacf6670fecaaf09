"""Choose a Mitsuba variant that renders on this machine, without ever taking the process down.

Why a probe in a subprocess: Dr.Jit's LLVM backend loads whichever libLLVM it finds (DRJIT_LIBLLVM_PATH, else
the highest `libLLVM*.so*` on the library path). LLVM 14 is refused, and LLVM 15 *aborts the process* at the
first render (`LLVM ERROR: Cannot select ... fmaximum`), with no Python exception to catch. So a candidate
library is tried in a child process first, and only a library that rendered there is handed to this process
(through DRJIT_LIBLLVM_PATH, before mitsuba is imported).

Order: cuda_ad_rgb when an NVIDIA GPU renders, llvm_ad_rgb when a libLLVM renders, else scalar_rgb with a
one-line warning naming the fix.
"""

from __future__ import annotations

import glob
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from functools import lru_cache

LLVM_FIX = "fix: apt-get install -y libllvm19 and export DRJIT_LIBLLVM_PATH=/usr/lib/x86_64-linux-gnu/libLLVM-19.so"

# Where Debian/Ubuntu and the LLVM apt repository put the shared library.
_LLVM_GLOBS = (
    "/usr/lib/x86_64-linux-gnu/libLLVM*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
)

# A render with every feature the stage uses (analytic disk, mesh, nearest-filtered bitmap, box filter).
_PROBE = r"""
import sys, mitsuba as mi
mi.set_variant(sys.argv[1])
import numpy as np
s = mi.load_dict({"type": "scene", "integrator": {"type": "path", "max_depth": 1},
  "sensor": {"type": "perspective", "fov": 30, "film": {"type": "hdrfilm", "width": 8, "height": 8,
    "pixel_format": "luminance", "component_format": "float32", "rfilter": {"type": "box"}},
    "sampler": {"type": "multijitter", "sample_count": 4},
    "to_world": mi.ScalarTransform4f.look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0])},
  "d": {"type": "disk", "emitter": {"type": "area", "radiance": {"type": "bitmap",
    "bitmap": mi.Bitmap(np.ones((3, 3), np.float32)), "raw": True, "filter_type": "nearest"}}}})
img = np.array(mi.render(s, seed=0))
assert img.shape == (8, 8, 1) and float(img.max()) == 1.0, img
print("PROBE-OK")
"""


@dataclass(frozen=True)
class VariantChoice:
    variant: str
    libllvm: str | None  # the library handed to Dr.Jit (llvm variant only)
    warning: str | None  # one line for the user when the choice is a fallback
    tried: tuple[str, ...]  # "candidate: outcome" for the record (versions.json)


def _llvm_major(path: str) -> int:
    m = re.search(r"libLLVM[-.]?(\d+)", os.path.basename(path))
    if m:
        return int(m.group(1))
    m = re.search(r"llvm-(\d+)", path)
    return int(m.group(1)) if m else -1


def llvm_candidates() -> list[str]:
    """Shared libLLVM files on this machine, newest major version first (one file per resolved library)."""
    seen: dict[str, str] = {}
    for pattern in _LLVM_GLOBS:
        for path in glob.glob(pattern):
            real = os.path.realpath(path)
            if os.path.isfile(real) and real not in seen:
                seen[real] = path
    return sorted(seen.values(), key=lambda p: (-_llvm_major(p), p))


def probe(variant: str, libllvm: str | None = None, timeout_s: float = 180.0) -> tuple[bool, str]:
    """Render a tiny scene with `variant` in a child process. Returns (ok, short reason)."""
    env = dict(os.environ)
    if libllvm is not None:
        env["DRJIT_LIBLLVM_PATH"] = libllvm
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE, variant], env=env, capture_output=True, text=True, timeout=timeout_s
        )
    except subprocess.TimeoutExpired:
        return False, f"timed out after {timeout_s:.0f} s"
    if proc.returncode == 0 and "PROBE-OK" in proc.stdout:
        return True, "ok"
    lines = [ln for ln in (proc.stderr or proc.stdout).strip().splitlines() if ln.strip()]
    return False, f"exit {proc.returncode}: {lines[-1][:160] if lines else 'no output'}"


def _gpu_present() -> bool:
    return os.path.exists("/dev/nvidia0") or shutil.which("nvidia-smi") is not None


@lru_cache(maxsize=8)
def choose_variant(requested: str = "auto") -> VariantChoice:
    """The variant to render with (see the module docstring). Sets DRJIT_LIBLLVM_PATH for llvm.

    Must run before mitsuba's LLVM backend starts in this process. `requested` is "auto" or a variant name;
    a requested variant that does not render here falls back the same way, with a warning.
    """
    tried: list[str] = []
    if requested in ("auto", "cuda_ad_rgb") and _gpu_present():
        ok, why = probe("cuda_ad_rgb")
        tried.append(f"cuda_ad_rgb: {why}")
        if ok:
            return VariantChoice("cuda_ad_rgb", None, None, tuple(tried))
    if requested == "scalar_rgb":
        return VariantChoice("scalar_rgb", None, None, tuple(tried))

    explicit = os.environ.get("DRJIT_LIBLLVM_PATH")
    # An explicit library is the user's choice: try only that one (a silent swap would hide their mistake).
    candidates = [explicit] if explicit else llvm_candidates()
    for lib in candidates:
        major = _llvm_major(lib)
        if not explicit and 0 <= major < 16:
            tried.append(f"{lib}: skipped (LLVM {major}: 14 is refused by Dr.Jit, 15 aborts at the first render)")
            continue
        if not os.path.isfile(lib):
            tried.append(f"{lib}: no such file")
            continue
        ok, why = probe("llvm_ad_rgb", lib)
        tried.append(f"{lib}: {why}")
        if ok:
            os.environ["DRJIT_LIBLLVM_PATH"] = lib
            return VariantChoice("llvm_ad_rgb", lib, None, tuple(tried))
    if explicit:
        # keep the bad library away from this process's Dr.Jit as well
        os.environ.pop("DRJIT_LIBLLVM_PATH", None)
    found = explicit if explicit else (", ".join(os.path.basename(c) for c in candidates) or "none")
    warning = f"warning: no usable libLLVM (tried: {found}); rendering with scalar_rgb, 6-10x slower; {LLVM_FIX}"
    return VariantChoice("scalar_rgb", None, warning, tuple(tried))


def set_variant(requested: str = "auto", warn=None):
    """Choose, announce (once, through `warn`, default stderr) and activate the variant. Returns (mi, choice)."""
    choice = choose_variant(requested)
    if choice.warning:
        _warn_once(choice.warning, warn)
    import mitsuba as mi

    if mi.variant() != choice.variant:
        mi.set_variant(choice.variant)
    return mi, choice


_warned: set[str] = set()


def _warn_once(message: str, warn=None) -> None:
    if message in _warned:
        return
    _warned.add(message)
    (warn or (lambda m: print(m, file=sys.stderr)))(message)
