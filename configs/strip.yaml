# Strips and rings of photographs (docs/adjustment.md, "The adjust stage"): seed 002's method closed from rendered
# images. Each case is rendered and detected; every model (consecutive pair; a ring also closes on its first photo)
# is relatively oriented from its own detections and turned into derived image coordinates (eq. 1A / 1B); the
# derived observations of all models go into one simultaneous adjustment in approaches A, C and D under Table 2's
# weighting cases 7 (unit), 3 (propagated, no orientation term) and 1 (propagated with the orientation's covariance,
# eq. 9A-9C), and a bundle adjusts the original film coordinates beside them. Control: spread8 (the four plan corners
# and four edge middles of the block's points), fixed; every other block point is a check point. Image mode is the
# detections as measured; comparator mode adds N(0, 1 um) and repeats 50 times (seeded).
#
# Four cases, two layouts, two cameras:
# - strip5: 5 stations 2.5 m apart along X at 10 m, each a little tilted and rolled (35 mm on APS-C, 63 % overlap);
# - ring6: a convergent ring of 6 stations on a 3 m circle parallel to the test field at 10 m, each aimed at the
#   field's centre (omega, phi from the aim; kappa varied), with a distorted 24 mm full-frame lens;
# - the same two as the seed's stereoplotter measured them: each model's derived coordinates formed through
#   projectors turned by their own 1 mrad (`projector_sigma_mrad`: a setting error, the reason the seed's half-photos
#   disagreed in its Table 4B), and in comparator mode each model measured on its own (`model_measurements:
#   independent`; the bundle takes every model's measurements). With the models' own least-squares relative
#   orientations approach D has nothing to absorb, and a photo's detections shared by two models are counted twice
#   (docs/adjustment.md); the plotter cases have neither.
# Size: 22 ROI renders of 140 targets on two planes (the front one 1.5 m nearer); about 6-7 minutes on two cores
# with --workers 2.
name: strip
image_sigma_um: 1.0
simulation: {trials: 200, seed: 2002}
compare:
  comparator_sigma_um: 1.0
  seed: 57
test_object:
  planes_y_m: [0, 1.5]
  x_m: {start: 0, stop: 13, step: 1}
  z_m: {start: 0, stop: 3, step: 0.75}
  target_diameter_m: 0.15
cameras:
  APS-C35:
    principal_distance_mm: 35.0
    format_mm: [23.6, 15.6]
    pixel_pitch_um: 7.5
    principal_point_mm: [0.05, -0.04]
  FF24-distorted:
    principal_distance_mm: 24.0
    format_mm: [36.0, 24.0]
    pixel_pitch_um: 9.0
    principal_point_mm: [-0.06, 0.08]
    distortion: {k1: -6.0e-5, k2: 4.0e-8, p1: 8.0e-6, p2: -5.0e-6}
render:
  roi: true
cases:
  - name: strip5
    camera: APS-C35
    stations: &strip
      - {position_m: [1.5, 10.0, 1.5], rotation_deg: [1.0, -1.5, 2.0]}
      - {position_m: [4.0, 10.2, 1.6], rotation_deg: [-0.5, 1.0, -1.0]}
      - {position_m: [6.5, 9.9, 1.4], rotation_deg: [0.8, 0.5, 1.5]}
      - {position_m: [9.0, 10.1, 1.5], rotation_deg: [-1.2, -0.8, -2.0]}
      - {position_m: [11.5, 10.0, 1.6], rotation_deg: [0.4, 1.2, 0.5]}
    adjustment: &adjustment
      models: strip
      control: {pattern: spread8}
      repetitions: 50
  - name: ring6
    camera: FF24-distorted
    stations: &ring
      - {position_m: [9.500, 10.000, 1.500], rotation_deg: [0.000, -17.969, 0]}
      - {position_m: [8.000, 10.000, 4.098], rotation_deg: [15.689, -8.873, 4]}
      - {position_m: [5.000, 10.000, 4.098], rotation_deg: [15.689, 8.873, -3]}
      - {position_m: [3.500, 10.000, 1.500], rotation_deg: [0.000, 17.969, 2]}
      - {position_m: [5.000, 10.000, -1.098], rotation_deg: [-15.689, 8.873, -5]}
      - {position_m: [8.000, 10.000, -1.098], rotation_deg: [-15.689, -8.873, 3]}
    adjustment:
      <<: *adjustment
      models: ring
  - name: strip5-plotter
    camera: APS-C35
    stations: *strip
    adjustment:
      <<: *adjustment
      projector_sigma_mrad: 1.0
      model_measurements: independent
  - name: ring6-plotter
    camera: FF24-distorted
    stations: *ring
    adjustment:
      <<: *adjustment
      models: ring
      projector_sigma_mrad: 1.0
      model_measurements: independent
