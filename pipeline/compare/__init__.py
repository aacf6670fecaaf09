"""Measured against predicted accuracy: the statistics and the per-mode evaluation."""
