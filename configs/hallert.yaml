# Orientation from the photographs (docs/orientation.md): each pair is oriented from its own detections -- relative
# orientation by the coplanarity condition, absolute orientation by the 7-parameter similarity to control points
# whose coordinates carry seeded N(0, control_sigma_mm) noise -- and judged at every other measured target (the
# check points) against Hallert's m (his separate plan and height adjustments) and the rigorous propagation.
# Two layouts away from the paper's fronto-parallel normal case, two control patterns each: a convergent pair
# (phi = +-10 deg, both aimed at the field's centre from 10.8 m) and a raised, tilted and rolled pair (omega 12 deg,
# phi +-12 deg, kappa 6 / -4 deg; configs/convergent.yaml's omega-kappa). corners4 = the four plan corners of the
# measured targets (rear plane), spread8 = those and the four edge middles (front plane), so the eight span the depth.
# The control sigma, 5 um, is of the order of the model's own errors (the detector's ~0.004 um on the film, ~2-8 um
# in the object), so both shares of the rigorous prediction count; the last case has survey-grade control (1 mm),
# where the control decides everything and Hallert's model of independent control errors should hold best.
# Size: configs/convergent.yaml's test field (2 planes of 5 x 7 targets) and camera at 6 um pixels (3933 x 2600),
# ROI renders, one image-mode realisation: 10 exposures, about 10-15 minutes on two shared cores.
name: hallert
image_sigma_um: 0.5
simulation:
  trials: 2000
  seed: 1949
compare:
  comparator_sigma_um: 0.5
  # 50 draws: one draw's check points are worth only nu 2-13 (they share the orientation's error), so 50 resolve a
  # 10 % error in a prediction (95 % interval +-4-8 %); each draw is one more orientation, ~0.1 s
  comparator_repetitions: 50
  image_repetitions: 1  # the orientation uses the first realisation only
  seed: 29
test_object:
  planes_y_m: [0, 2]
  x_m: {start: 0, stop: 6, step: 1.5}
  z_m: {start: 0, stop: 3, step: 0.5}
  target_diameter_m: 0.15
cameras:
  APS-C20-6um:
    principal_distance_mm: 20.0
    format_mm: [23.6, 15.6]
    pixel_pitch_um: 6.0
    principal_point_mm: [-0.07, 0.05]
render:
  roi: true
cases:
  - name: phi10-corners4
    camera: APS-C20-6um
    stations:
      - {position_m: [1.129, 10.612, 1.5], rotation_deg: [0, 10, 0]}
      - {position_m: [4.871, 10.612, 1.5], rotation_deg: [0, -10, 0]}
    orientation:
      method: photos
      control: {pattern: corners4}
      control_sigma_mm: 0.005
      control_noise_seed: 101
  - name: phi10-spread8
    camera: APS-C20-6um
    stations:
      - {position_m: [1.129, 10.612, 1.5], rotation_deg: [0, 10, 0]}
      - {position_m: [4.871, 10.612, 1.5], rotation_deg: [0, -10, 0]}
    orientation:
      method: photos
      control: {pattern: spread8}
      control_sigma_mm: 0.005
      control_noise_seed: 102
  - name: omega-kappa-corners4
    camera: APS-C20-6um
    stations:
      - {position_m: [0.921, 10.318, 3.534], rotation_deg: [12, 12, 6]}
      - {position_m: [5.079, 10.318, 3.534], rotation_deg: [12, -12, -4]}
    orientation:
      method: photos
      control: {pattern: corners4}
      control_sigma_mm: 0.005
      control_noise_seed: 103
  - name: omega-kappa-spread8
    camera: APS-C20-6um
    stations:
      - {position_m: [0.921, 10.318, 3.534], rotation_deg: [12, 12, 6]}
      - {position_m: [5.079, 10.318, 3.534], rotation_deg: [12, -12, -4]}
    orientation:
      method: photos
      control: {pattern: spread8}
      control_sigma_mm: 0.005
      control_noise_seed: 104
  - name: phi10-spread8-survey
    camera: APS-C20-6um
    stations:
      - {position_m: [1.129, 10.612, 1.5], rotation_deg: [0, 10, 0]}
      - {position_m: [4.871, 10.612, 1.5], rotation_deg: [0, -10, 0]}
    orientation:
      method: photos
      control: {pattern: spread8}
      control_sigma_mm: 1.0
      control_noise_seed: 105
