image_width: 2448
image_height: 2048
camera_name: acv_pg
camera_matrix:
  rows: 3
  cols: 3
  data: [14492.75, 0, 1223.5, 0, 14480.25, 1021.75, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.08, 0.125, 0.00015, -0.00025, 0.0375]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [14492.75, 0, 1223.5, 0, 0, 14480.25, 1021.75, 0, 0, 0, 1, 0]
