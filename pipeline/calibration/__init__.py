"""Calibration and orientation of photographs of a test field: start values, the self-calibrating bundle with
gross-error rejection, and the check points' errors against their prediction."""
