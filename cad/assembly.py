"""The whole end effector for CQ-editor (thesis Fig 2.2-2.4): every part located and coloured.

Set EXPLODE to a few tens of mm for an exploded view.  Elsewhere: ``python cad/assembly.py``
prints the envelope; ``leafkit cad check`` measures the requirements on the same model.
"""

from __future__ import annotations

import sys
from pathlib import Path

try:
    import leafkit  # noqa: F401
except ImportError:  # CQ-editor's Python without leafkit installed: use this checkout
    sys.path.insert(0, str(Path(globals().get("__file__", "cad/x.py")).resolve().parents[1]))

from leafkit.cad import load
from leafkit.cad.assembly import assembly, bounding_box

OVERRIDES: list[str] = []  # e.g. ["tray.holes=16", "tray.radius=auto"]
EXPLODE = 0.0  # mm per stack level

params = load(overrides=OVERRIDES)
result = assembly(params, explode=EXPLODE)

if "show_object" in globals():  # running inside CQ-editor
    globals()["show_object"](result, name="end_effector")
elif __name__ == "__main__":
    lo, hi = bounding_box(params)
    print("envelope: " + " x ".join(f"{b - a:.1f}" for a, b in zip(lo, hi)) + " mm")
