"""Trilobe shaft for CQ-editor (thesis Fig 2.3).

Open this file in CQ-editor to see the part built from cad/end_effector.yaml; edit the YAML,
or put overrides in OVERRIDES below, and re-run.  Elsewhere it is an ordinary module:
``python cad/shaft.py`` prints the part's size and volume, and ``leafkit cad export --parts shaft``
writes its STL/STEP.  Trilobe shaft: lobed prism on the axis, z in [0, shaft_length], index rib along the lobe on +x; D-bore from the bottom (flat on +x).
"""

from __future__ import annotations

import sys
from pathlib import Path

try:
    import leafkit  # noqa: F401
except ImportError:  # CQ-editor's Python without leafkit installed: use this checkout
    sys.path.insert(0, str(Path(globals().get("__file__", "cad/x.py")).resolve().parents[1]))

from leafkit.cad import build, load

OVERRIDES: list[str] = []  # e.g. ["tray.holes=16", "tray.radius=auto"]

params = load(overrides=OVERRIDES)
result = build("shaft", params)

if "show_object" in globals():  # running inside CQ-editor
    globals()["show_object"](result, name="shaft")
elif __name__ == "__main__":
    bb = result.val().BoundingBox()
    print(f"shaft: {bb.xlen:.1f} x {bb.ylen:.1f} x {bb.zlen:.1f} mm, {result.val().Volume() / 1000:.1f} cm^3")
