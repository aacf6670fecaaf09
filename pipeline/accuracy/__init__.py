"""Accuracy models: the closed forms of the source papers and the rigorous covariance, and the predictions."""
