"""Least-squares adjustment: intersection now; resection, orientation and the bundle build on it."""
