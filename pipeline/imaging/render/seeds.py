"""Seeds of the render: one SeedSequence per exposure, split into tracing and sensor noise, and one per
image-mode realisation (no key shared)."""

from __future__ import annotations

import numpy as np

from ...config import Config

# exposure_seed's children are (case, exposure, 0), the tracing, and (case, exposure, 1), the sensor noise, of the
# rendered image: realisations take their own branch so that no key is shared
REALISATION_BRANCH = 2


def realisation_seed(config: Config, case_index: int, exposure_index: int, k: int) -> np.random.SeedSequence:
    """The seed of image-mode realisation k >= 1 of an exposure (split like an exposure's by split_seed)."""
    return np.random.SeedSequence(config.render.seed, spawn_key=(case_index, exposure_index, REALISATION_BRANCH, k))


def exposure_seed(config: Config, case_index: int, exposure_index: int) -> np.random.SeedSequence:
    """The seed of one exposure: a child of render.seed keyed by its case and station position."""
    return np.random.SeedSequence(config.render.seed, spawn_key=(case_index, exposure_index))


def split_seed(seed_seq: np.random.SeedSequence) -> tuple[np.random.SeedSequence, np.random.SeedSequence]:
    """(tracing seed, sensor-noise seed) of an exposure's seed: one definition for the full render and for a
    sensor re-applied to a kept linear render, which must draw the same noise."""
    tracing, noise = seed_seq.spawn(2)
    return tracing, noise


def tracing_seed(seed_seq: np.random.SeedSequence) -> int:
    """The integer seed trace_pixels hashes: < 2^31, which leaves room for the scalar path's window offsets."""
    return int(seed_seq.generate_state(1, dtype=np.uint32)[0] >> 1)
