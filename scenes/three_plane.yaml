# The three-plane test object as the render stage builds it. Read by pipeline/testfield/plates.py (plate layout) and
# pipeline/imaging/render/ (integrator, radiances); the target points themselves come from the config's test_object.
# Object frame as in the paper: X along the base, Y depth (towards the stations), Z up; metres.
# Design and justification: docs/render.md.

# Only emitters are seen directly (max_depth 1): every surface is an emitter of known radiance or black, so
# the image has no lighting noise and the disc edge is the only thing the samples integrate.
integrator: {type: path, max_depth: 1}
radiance:
  white: 1.0        # disc and marker white modules (linear)
  black: 0.0        # backing plate, marker black modules, background

# One plate per target, lengths in units of the disc diameter d (test_object.target_diameter_m, 0.2 m in the
# paper config), offsets measured from the target point (the disc centre) along +X (right) and +Z (up).
plate:
  marker_dictionary: DICT_5X5_1000   # cv2.aruco; marker id = target_id (0..599), Hamming distance >= 3
  marker_modules: 7                  # 5 x 5 data + 1 black border module each side
  quiet_zone_modules: 1              # white ring around the marker (ArUco needs a light surround)
  module: 0.15                       # 0.03 m: >= 6.7 px per module at the smallest scale (case 1, 45 m, c 100 mm)
  marker_centre: [1.425, 0.0]        # 0.25 d of black between the disc edge and the quiet zone
  plate_min: [-0.75, -0.75]          # black square surround: 0.25 d of black around the disc
  plate_max: [2.25, 0.75]
  backing_offset: 0.005              # the black backing sits 1 mm behind the disc and marker (no z-fighting)
