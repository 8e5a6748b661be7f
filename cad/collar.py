"""Shaft collar for CQ-editor (thesis Fig 2.2).

Open this file in CQ-editor to see the part built from cad/end_effector.yaml; edit the YAML,
or put overrides in OVERRIDES below, and re-run.  Elsewhere it is an ordinary module:
``python cad/collar.py`` prints the part's size and volume, and ``leafkit cad export --parts collar``
writes its STL/STEP.  Shaft collar: tube z in [0, length]; the punch stem enters from below, the plunger from above; 2 set screws.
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
result = build("collar", params)

if "show_object" in globals():  # running inside CQ-editor
    globals()["show_object"](result, name="collar")
elif __name__ == "__main__":
    bb = result.val().BoundingBox()
    print(f"collar: {bb.xlen:.1f} x {bb.ylen:.1f} x {bb.zlen:.1f} mm, {result.val().Volume() / 1000:.1f} cm^3")
