# CI-sized end-to-end run: one case per camera (paper cases 7 and 17) at a coarser pixel pitch (30 µm instead of
# 10 µm, ~1/9 of the pixels) with targets 1.5 x larger so that every marker still decodes (>= 6 px per module),
# and every third target column: a third of the targets, since the rim passes and the disc fits scale with them.
name: quick
image_sigma_um: 5.0
simulation:
  trials: 2000
  seed: 1982
render:
  # half the default samples on the rim pixels that stay traced (the discs that a nearer plate hides in part, and
  # rims within a pixel of a plate outline); every other rim pixel gets its exact covered area (docs/render.md)
  edge_spp: 2048
compare:
  comparator_sigma_um: 5.0
  comparator_repetitions: 10
  image_repetitions: 2  # two sensor-noise realisations keep the CI run short
  seed: 7
test_object:
  planes_y_m: [0, 2, 3]
  x_m: {start: 0, stop: 24, step: 3}
  z_m: {start: 0, stop: 14, step: 2}
  target_diameter_m: 0.3
cameras:
  P-31-coarse: {preset: P-31, pixel_pitch_um: 30}
  C-120-coarse: {preset: C-120, pixel_pitch_um: 30}
cases:
  - name: "7"
    camera: P-31-coarse
    coverage_mm: [117, 117]
    stations:
      - position_m: [0, 25, 2]
      - position_m: [5, 25, 2]
  - name: "17"
    camera: C-120-coarse
    coverage_mm: [80, 80]
    stations:
      - position_m: [0.0, 12, 2]
      - position_m: [1.2, 12, 2]
