image_width: 640
image_height: 480
camera_name: narrow_stereo/right
camera_matrix:
  rows: 3
  cols: 3
  data: [430.04, 0, 316.37, 0, 429.77, 242.18, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.3288, 0.1102, -0.00031, 0.00044, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [0.99998576, -0.00120805236, -0.00519810699, 0.00119193241, 0.999994475, -0.00310310031, 0.00520182698, 0.00309686033, 0.999981675]
projection_matrix:
  rows: 3
  cols: 4
  data: [427.51, 0, 318.74, -30.267708, 0, 427.51, 241.06, 0, 0, 0, 1, 0]
