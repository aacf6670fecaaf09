"""The Mitsuba renderer of the test field: scene, tracer, truth and the run-folder cache."""
