"""The test field: target grid, plate design and what a camera can measure of it."""
