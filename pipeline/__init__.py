"""Close-range photogrammetry accuracy validation: predict, render, detect, triangulate, compare, report."""

__version__ = "0.1.0"
