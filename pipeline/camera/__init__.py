"""Camera model: interior orientation, lens distortion, pixel mapping and frame conventions (numpy, no I/O)."""
