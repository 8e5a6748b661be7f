"""Die / cutting plate for CQ-editor (thesis Fig 2.2).

Open this file in CQ-editor to see the part built from cad/end_effector.yaml; edit the YAML,
or put overrides in OVERRIDES below, and re-run.  Elsewhere it is an ordinary module:
``python cad/die.py`` prints the part's size and volume, and ``leafkit cad export --parts die``
writes its STL/STEP.  Die / cutting plate: centred on the punch axis, z in [0, thickness]; the leaf lies on its top.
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
result = build("die", params)

if "show_object" in globals():  # running inside CQ-editor
    globals()["show_object"](result, name="die")
elif __name__ == "__main__":
    bb = result.val().BoundingBox()
    print(f"die: {bb.xlen:.1f} x {bb.ylen:.1f} x {bb.zlen:.1f} mm, {result.val().Volume() / 1000:.1f} cm^3")
