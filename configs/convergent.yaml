# Convergent photographs of a two-plane test field (planes 2 m apart, 5 x 7 targets each) with a 16 MP APS-C
# camera (4917 x 3250 px of 4.8 um) and a 20 mm lens, its principal point off the sensor centre: one pair turned
# by phi = +-15 deg about the vertical, one pair raised and tilted down (omega 12 deg), turned by phi = +-12 deg and
# rolled (kappa 6 and -4 deg). Both aim at the field's centre from 10 m. The discs are seen at 2-37 deg incidence,
# so the detector must correct each one's perspective eccentricity and choose the right plate normal; the
# triangulation is the rigorous one (no normal-case formula applies). The front plane hides part of the rear one.
name: convergent
image_sigma_um: 0.5
simulation:
  trials: 4000
  seed: 515
compare:
  comparator_sigma_um: 0.5
  comparator_repetitions: 20
  image_repetitions: 8
  seed: 23
test_object:
  planes_y_m: [0, 2]
  x_m: {start: 0, stop: 6, step: 1.5}
  z_m: {start: 0, stop: 3, step: 0.5}
  target_diameter_m: 0.15
cameras:
  APS-C20:
    principal_distance_mm: 20.0
    format_mm: [23.6, 15.6]
    pixel_pitch_um: 4.8
    principal_point_mm: [-0.07, 0.05]
render:
  roi: true
cases:
  - name: phi15
    camera: APS-C20
    stations:
      - position_m: [0.412, 10.409, 1.5]
        rotation_deg: [0, 15, 0]
      - position_m: [5.588, 10.409, 1.5]
        rotation_deg: [0, -15, 0]
  - name: omega-kappa
    camera: APS-C20
    stations:
      - position_m: [0.921, 10.318, 3.534]
        rotation_deg: [12, 12, 6]
      - position_m: [5.079, 10.318, 3.534]
        rotation_deg: [12, -12, -4]
