%YAML 1.2
---
# T_depth^cam of the thesis (section 4.2.2), the RealSense D435i depth-to-colour extrinsic.
# Meaning: p_color = R p_depth + t, metres (depth-camera frame -> colour-camera frame).
# T_depth_to_color has element (3,2) = -0.000196642708: the thesis prints +0.000196642708,
# which makes the rotation non-orthonormal (rows 2 and 3 dot product 3.9e-4); with the
# minus sign it is orthonormal to 3e-8. T_depth_to_color_as_printed keeps the printed values.
T_depth_to_color: !!opencv-matrix
   rows: 4
   cols: 4
   dt: d
   data: [ 0.99999618530300005, 0.0020355698650000001, 0.001876220456,
       0.0147790554911, -0.0020359351700000002, 0.99999791383699999,
       0.00019282358699999999, 0.00018294130850000001,
       -0.0018758240600000001, -0.00019664270800000001,
       0.99999821186100002, 0.00020624314490000001, 0., 0., 0., 1. ]
T_depth_to_color_as_printed: !!opencv-matrix
   rows: 4
   cols: 4
   dt: d
   data: [ 0.99999618530300005, 0.0020355698650000001, 0.001876220456,
       0.0147790554911, -0.0020359351700000002, 0.99999791383699999,
       0.00019282358699999999, 0.00018294130850000001,
       -0.0018758240600000001, 0.00019664270800000001,
       0.99999821186100002, 0.00020624314490000001, 0., 0., 0., 1. ]
source: "thesis section 4.2.2, T_depth^cam (one sign restored, see comment)"
