# USB board camera ELP-USBFHD01M-L21: P1 and D1 of the thesis (section 4.2.1).
#
# P1 is complete.  D1 = (k1, k2, p1, p2, k3) is truncated in the thesis text: only
# "-0.0025829818360963387, 0.35058193751798555)" survives, i.e. p2 and k3.  k1, k2 and
# p1 are unknown and stored as null.  The image size is not given either (cx, cy close
# to (662, 394) suggest a 1280x720 stream, but the thesis does not say so).
#
# leafkit refuses to build a camera from this file until the unknowns are supplied:
#   CameraModel.from_file(path, fill={"k1": ..., "k2": ..., "p1": ...}, size=(1280, 720))
format: leafkit-camera/1
name: ELP-USBFHD01M-L21 USB board camera (thesis P1/D1)
source: "thesis section 4.2.1, P1 and D1 (USB board camera ELP-USBFHD01M-L21); D1 truncated in the text"
image_width: null    # not given in the thesis
image_height: null   # not given in the thesis
camera_matrix:
  - [654.98866183279665, 0.0, 662.02409727903864]
  - [0.0, 639.94394769101689, 394.28107906715690]
  - [0.0, 0.0, 1.0]
distortion_model: opencv
distortion_coefficients:
  k1: null    # unknown: lost in the thesis text
  k2: null    # unknown: lost in the thesis text
  p1: null    # unknown: lost in the thesis text
  p2: -0.0025829818360963387
  k3: 0.35058193751798555
unknown: [k1, k2, p1, image_width, image_height]
note: "D1 is truncated in the thesis (only p2 and k3 survive) and the image size is not given"
