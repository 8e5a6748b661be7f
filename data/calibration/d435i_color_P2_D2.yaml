%YAML 1.2
---
# RealSense D435i colour camera: P2 and D2 of the thesis (section 4.2.1), 640x480.
# OpenCV FileStorage YAML as OpenCV's calibration sample writes it.
camera_name: RealSense D435i colour (thesis P2/D2)
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 612.547119140625, 0., 319.91510009765625, 0.,
       611.44940185546875, 236.07823181152344, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -0.43451595608600002, 0.15655811756599999,
       -0.0067845846483400004, 0.0079211752096100003, 0. ]
source: "thesis section 4.2.1, P2 and D2 (RealSense D435i RGB camera); D2 = (k1, k2, p1, p2, k3); image size 640x480"
distortion_order: "k1, k2, p1, p2, k3"
