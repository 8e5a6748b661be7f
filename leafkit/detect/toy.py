"""A toy detection dataset of drawn shapes, written in the YOLO layout.

Not a stand-in for leaves (use :mod:`leafkit.synth` for that): it exists so the
detector's tests and smoke runs can check the whole chain -- reading the layout,
augmenting, training, evaluating -- in seconds and without any other package
area.  Targets are filled, roughly horizontal green ellipses (class 0); distractors
are brown rectangles and thin vertical green bars, which are not labelled.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def make_shapes_dataset(
    out_dir: str | Path,
    n_train: int = 16,
    n_test: int = 8,
    size: tuple[int, int] = (128, 96),
    seed: int = 0,
    max_objects: int = 3,
) -> Path:
    """Write ``n_train`` + ``n_test`` images of ``size`` (width, height) and their labels; returns ``out_dir``."""
    import cv2
    import yaml

    from leafkit.fsutil import atomic_path, atomic_write

    out = Path(out_dir)
    rng = np.random.default_rng(seed)
    w, h = size
    for split, n in (("train", n_train), ("test", n_test)):
        (out / "images" / split).mkdir(parents=True, exist_ok=True)
        (out / "labels" / split).mkdir(parents=True, exist_ok=True)
        for k in range(n):
            base = rng.integers(40, 90)
            img = np.full((h, w, 3), 0, np.uint8)
            img[:] = (base + 20, base, base // 2)  # soil-ish background (BGR)
            noise = rng.normal(0, 6, img.shape)
            img = np.clip(img + noise, 0, 255).astype(np.uint8)
            for _ in range(rng.integers(0, 3)):
                x0, y0 = int(rng.integers(0, w - 10)), int(rng.integers(0, h - 10))
                cv2.rectangle(img, (x0, y0), (x0 + int(rng.integers(6, 20)), y0 + int(rng.integers(6, 20))), (40, 70, 120), -1)
            for _ in range(rng.integers(0, 2)):
                x0 = int(rng.integers(0, w - 4))
                cv2.rectangle(img, (x0, 0), (x0 + 3, h - 1), (40, 150, 40), -1)
            lines = []
            for _ in range(rng.integers(1, max_objects + 1)):
                ax, ay = float(rng.uniform(0.08, 0.2) * w), float(rng.uniform(0.04, 0.09) * h)
                cx, cy = float(rng.uniform(ax, w - ax)), float(rng.uniform(ay, h - ay))
                green = (int(rng.integers(20, 60)), int(rng.integers(150, 230)), int(rng.integers(20, 80)))
                cv2.ellipse(img, (int(round(cx)), int(round(cy))), (int(round(ax)), int(round(ay))), 0, 0, 360, green, -1)
                lines.append(f"0 {cx / w:.6f} {cy / h:.6f} {2 * round(ax) / w:.6f} {2 * round(ay) / h:.6f}")
            name = f"{split}_{k:04d}"
            with atomic_path(out / "images" / split / f"{name}.png") as tmp:
                cv2.imwrite(str(tmp), img)
            with atomic_write(out / "labels" / split / f"{name}.txt") as fh:
                fh.write("\n".join(lines) + "\n")
    with atomic_write(out / "data.yaml") as fh:
        yaml.safe_dump({"path": str(out), "train": "images/train", "test": "images/test", "nc": 1,
                        "names": ["leaf"], "synthetic": True, "toy": True}, fh)
    return out
