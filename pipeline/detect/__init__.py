"""Target detection: find, identify and locate every target plate in an image at sub-pixel precision
(docs/detect.md). `detector.detect_image` is the entry point; the stage wrapper is `pipeline.stages.detect`."""
