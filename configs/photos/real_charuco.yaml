# Nine real photographs of a ChArUco board shown on a monitor (../shared/real/charuco_monitor, see its README):
# one camera calibrated from them, a spread tenth of the corners held out as check points.
name: real_charuco
photos:
  - glob: ../../../shared/real/charuco_monitor/*.jpg
camera: {calibrate: true, free: [c, pp, k1, k2, k3, p1, p2]}
test_field:
  board: {type: charuco, squares: [18, 9], square_m: 0.020, marker_m: 0.015, dictionary: DICT_4X4_250}
check_points: {share: 0.1}
twin: {spp: 16, blur_sigma_px: 0.7, seed: 0}  # the estimated network rendered and measured again
