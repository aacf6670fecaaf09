# Thirteen real stereo pairs of a chessboard (../shared/real/stereo_chessboard, see its README): both cameras
# calibrated with the rig's relative pose held the same at every station (left07.jpg and right07.jpg are station
# 07). The square size is not known, so lengths are in squares.
name: real_stereo
photos:
  - glob: ../../../shared/real/stereo_chessboard/left*.jpg
    camera: left
  - glob: ../../../shared/real/stereo_chessboard/right*.jpg
    camera: right
cameras:
  left: {calibrate: true, free: [c, pp, k1, k2, k3, p1, p2]}
  right: {calibrate: true, free: [c, pp, k1, k2, k3, p1, p2]}
rig: {cameras: [left, right]}
test_field:
  board: {type: chessboard, squares: [10, 7], square_m: 1.0}
check_points: {share: 0.1}
twin: {spp: 16, blur_sigma_px: 0.7, seed: 0}  # the estimated network rendered and measured again
