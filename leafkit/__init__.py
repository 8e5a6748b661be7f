"""leafkit: in-field robotic leaf sampling, from the thesis to working software.

The package regenerates the sizing, CAD parts, camera calibration, leaf
detection, RGB-D fusion and field evaluation of "The mechanical and algorithmic
design of in-field robotic leaf sampling device" (UIUC, 2021), and drives the
end effector over serial.  Submodules are imported lazily so that
``import leafkit`` stays fast (torch, open3d and cadquery load only when used).
"""

from leafkit.errors import LeafkitError

__version__ = "0.1.0"
__all__ = ["LeafkitError", "__version__"]
