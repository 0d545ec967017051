%YAML:1.0
---
image_width: 2448
image_height: 2048
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 14492.75, 0., 1223.5, 0., 14480.25, 1021.75, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.080000000000000002, 0.125, 0.00014999999999999999,
       -0.00025000000000000001, 0.037499999999999999 ]
