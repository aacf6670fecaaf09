"""Imaging: the sensor model, analytic test images and the Mitsuba renderer."""
