# A modern digital camera on the three-plane test field: a 24 MP full-frame body (6000 x 4000 px of 6 um, 36 x 24
# mm) with a 35 mm lens whose principal point is off the sensor centre, once as a calibrated pinhole and once with
# the lens distortion left in the photographs (barrel plus decentring: the corners move by ~44 px), which the
# detector must remove before triangulation. Stations 15 m from the field, 4 m apart (normal case).
name: modern_camera
image_sigma_um: 1.0
simulation:
  trials: 4000
  seed: 2024
compare:
  comparator_sigma_um: 1.0
  comparator_repetitions: 20
  image_repetitions: 6
  seed: 11
render:
  roi: true  # windows around the plates only: the target pixels are bitwise the full frame's, in a third of the time
test_object:
  planes_y_m: [0, 2, 3]
  x_m: {start: -2, stop: 12, step: 1}
  z_m: {start: -3, stop: 7, step: 1.25}
  target_diameter_m: 0.2
cameras:
  FF35:
    principal_distance_mm: 35.0
    format_mm: [36.0, 24.0]
    pixel_pitch_um: 6.0
    principal_point_mm: [0.12, -0.08]
  FF35-distorted:
    principal_distance_mm: 35.0
    format_mm: [36.0, 24.0]
    pixel_pitch_um: 6.0
    principal_point_mm: [0.12, -0.08]
    distortion: {k1: -2.5e-5, k2: 2.0e-8, p1: 1.0e-5, p2: -6.0e-6}
cases:
  - name: pinhole
    camera: FF35
    stations:
      - position_m: [3, 15, 2]
      - position_m: [7, 15, 2]
  - name: distorted
    camera: FF35-distorted
    stations:
      - position_m: [3, 15, 2]
      - position_m: [7, 15, 2]
