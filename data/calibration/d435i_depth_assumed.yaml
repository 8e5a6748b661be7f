%YAML 1.2
---
# RealSense D435i depth stream: NOT in the thesis. Engineering choice: a typical
# D435i depth stream at 640x480, fx = fy = 385.0, cx = 320.0, cy = 240.0, no distortion.
# Replace with your device's values (librealsense: profile.get_intrinsics()).
camera_name: "RealSense D435i depth (assumed: not in the thesis)"
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 385., 0., 320., 0., 385., 240., 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ 0., 0., 0., 0., 0. ]
source: "assumed (not in the thesis): typical D435i depth stream at 640x480"
