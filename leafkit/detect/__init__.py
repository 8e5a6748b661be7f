"""Leaf detection (thesis chapter 3): YOLOv3-family models, loss, data, training, AP and inference.

One concern per module:

- :mod:`~leafkit.detect.model` -- YOLOv3 (Darknet-53, three scales) and YOLOv3-tiny, built from Darknet sections
- :mod:`~leafkit.detect.loss` -- the YOLOv3 loss
- :mod:`~leafkit.detect.boxes` -- IoU, NMS and box formats in torch
- :mod:`~leafkit.detect.anchors` -- anchors fitted to the training boxes by k-means
- :mod:`~leafkit.detect.data` -- the YOLO dataset layout, letterboxing and the Table 3.1 augmentations
- :mod:`~leafkit.detect.cue` -- the depth cues (horizontality and facing of the surface at each pixel), the inputs of ``rgbh`` / ``rgbhv`` models
- :mod:`~leafkit.detect.train` -- training configurations (``thesis``, ``quick``, ``smoke``) and the loop
- :mod:`~leafkit.detect.metrics` -- AP@0.5 with all-point interpolation
- :mod:`~leafkit.detect.darknet` -- reading and writing Darknet ``.cfg`` and ``.weights``
- :mod:`~leafkit.detect.infer` -- :class:`Detector`: load a checkpoint, predict boxes on an image

Heavy imports (torch) happen when a submodule is imported, not here.
"""
