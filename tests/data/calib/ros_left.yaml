image_width: 640
image_height: 480
camera_name: narrow_stereo/left
camera_matrix:
  rows: 3
  cols: 3
  data: [429.12, 0, 320.55, 0, 428.83, 240.92, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.3302, 0.1128, 0.00041, -0.00023, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [0.9999815, -0.0010089923, -0.00599845401, 0.000990992368, 0.999995, -0.00300297699, 0.00600145399, 0.00299697701, 0.9999775]
projection_matrix:
  rows: 3
  cols: 4
  data: [427.51, 0, 318.74, 0, 0, 427.51, 241.06, 0, 0, 0, 1, 0]
