"""Dr.Jit reads NumPy arrays in place and can read past their end: the tracer pads what it hands over.

The script below puts a uint32 array so that it ends exactly at a page that may not be read, compiles a gather
kernel at 2^23 lanes and launches it again at 783,352 lanes (the sizes of the ROI render of paper case 11 that
killed the process). Unpadded, the last partial block is loaded whole and the child dies of SIGSEGV; padded by
`tracer.padded_for_jit`, it reads nothing past the array. A subprocess, because the failure is a crash."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from pipeline.imaging.render.tracer import padded_for_jit
from pipeline.imaging.variant import choose_variant

SCRIPT = r"""
import ctypes, mmap, sys
import numpy as np
import mitsuba as mi
mi.set_variant("llvm_ad_rgb")
import drjit as dr
from pipeline.imaging.render.tracer import padded_for_jit

def guarded(n, pad):
    values = np.arange(n, dtype=np.uint32)
    if pad:
        values = padded_for_jit(values)
    page = mmap.PAGESIZE
    pages = values.nbytes // page + 2
    buf = mmap.mmap(-1, pages * page, prot=mmap.PROT_READ | mmap.PROT_WRITE)
    addr = ctypes.addressof(ctypes.c_char.from_buffer(buf))
    assert ctypes.CDLL(None).mprotect(ctypes.c_void_p(addr + (pages - 1) * page), page, 0) == 0
    arr = np.frombuffer(buf, dtype=np.uint32, count=len(values), offset=(pages - 1) * page - values.nbytes)
    arr[:] = values
    return arr, buf

pad = sys.argv[1] == "pad"
for n in (1 << 23, 783352):
    arr, buf = guarded(n, pad)
    v = mi.Float(dr.gather(mi.UInt32, mi.UInt32(arr), dr.arange(mi.UInt32, n)) % 7)
    dr.eval(v)
print("read", flush=True)
"""


def test_padding_keeps_the_values_and_fills_whole_blocks():
    values = np.arange(783352, dtype=np.uint32)
    padded = padded_for_jit(values)
    assert len(padded) % 64 == 0 and len(padded) - len(values) < 64
    np.testing.assert_array_equal(padded[: len(values)], values)
    assert not padded[len(values) :].any()


def test_unpadded_arrays_are_read_past_their_end_and_padded_ones_are_not():
    choice = choose_variant()
    if choice.variant != "llvm_ad_rgb":
        pytest.skip(f"the LLVM variant does not render on this machine ({choice.variant})")
    env = {**os.environ, "DRJIT_LIBLLVM_PATH": choice.libllvm}

    def child(mode: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-c", SCRIPT, mode], capture_output=True, text=True, timeout=300,
                              env=env)  # fmt: skip

    padded = child("pad")
    assert padded.returncode == 0 and "read" in padded.stdout, padded.stderr[-2000:]
    unpadded = child("nopad")
    # the reason for the padding: if this starts passing, Dr.Jit no longer over-reads and the padding can go
    assert unpadded.returncode == -signal.SIGSEGV, (unpadded.returncode, unpadded.stderr[-2000:])
