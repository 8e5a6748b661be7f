# RealSense D435i rig of the thesis, in one file (leafkit-rig/1).
# color: P2/D2 (thesis 4.2.1), 640x480.  T_depth_to_color: T_depth^cam (thesis 4.2.2) with the
# sign of element (3,2) restored (see d435i_T_depth_to_color.yaml); p_color = R p_depth + t.
# depth: NOT in the thesis; a typical D435i depth stream (fx = fy = 385, cx = 320, cy = 240, no distortion).
format: leafkit-rig/1
color:
  name: RealSense D435i colour (thesis P2/D2)
  image_width: 640
  image_height: 480
  camera_matrix:
  - [612.547119140625, 0.0, 319.91510009765625]
  - [0.0, 611.4494018554688, 236.07823181152344]
  - [0.0, 0.0, 1.0]
  distortion_coefficients: [-0.434515956086, 0.156558117566, -0.00678458464834, 0.00792117520961,
    0.0]
depth:
  name: 'RealSense D435i depth (assumed: not in the thesis)'
  image_width: 640
  image_height: 480
  camera_matrix:
  - [385.0, 0.0, 320.0]
  - [0.0, 385.0, 240.0]
  - [0.0, 0.0, 1.0]
  distortion_coefficients: []
T_depth_to_color:
- [0.999996185303, 0.002035569865, 0.001876220456, 0.0147790554911]
- [-0.00203593517, 0.999997913837, 0.000192823587, 0.0001829413085]
- [-0.00187582406, -0.000196642708, 0.999998211861, 0.0002062431449]
- [0.0, 0.0, 0.0, 1.0]
T_depth_to_color_meaning: p_color = R @ p_depth + t (metres)
