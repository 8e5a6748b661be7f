"""The dataset layout (leafkit.io.dataset): YOLO labels, frames, data.yaml."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter
from leafkit.io import dataset as layout


@settings(max_examples=40, deadline=None)
@given(
    boxes=st.lists(
        st.tuples(st.floats(0, 600), st.floats(0, 440), st.floats(1, 200), st.floats(1, 200)), min_size=0, max_size=6
    )
)
def test_yolo_round_trip(boxes, tmp_path_factory):
    size = (640, 480)
    b = np.array([[x, y, min(x + w, 640), min(y + h, 480)] for x, y, w, h in boxes], float).reshape(-1, 4)
    b = b[(b[:, 2] - b[:, 0] > 0.5) & (b[:, 3] - b[:, 1] > 0.5)]
    path = tmp_path_factory.mktemp("y") / "a.txt"
    path.write_text(layout.boxes_to_yolo(b, size))
    got, cls = layout.read_yolo(path, size)
    # an exact duplicate line is one box (as in training): the boxes of the distinct lines, in order
    lines = path.read_text().splitlines()
    first = [i for i, line in enumerate(lines) if line not in lines[:i]]
    np.testing.assert_allclose(got, b[first], atol=640 * 1e-6)  # six decimals
    assert np.all(cls == 0)
    for line in path.read_text().splitlines():
        vals = [float(v) for v in line.split()[1:]]
        assert all(0 <= v <= 1 for v in vals)


def test_yolo_text_format():
    text = layout.boxes_to_yolo(np.array([[0, 0, 320, 240]]), (640, 480))
    assert text == "0 0.250000 0.250000 0.500000 0.500000\n"


def test_frame_round_trip_keeps_true_colours(tmp_path):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    rgb[0, 0] = (255, 0, 0)  # pure red in RGB
    depth = rng.integers(0, 5000, (40, 60), dtype=np.uint16)
    boxes = np.array([[1.0, 2.0, 30.0, 40.0]])
    paths = layout.write_frame(tmp_path, "train", "f0", rgb, depth, boxes, {"synthetic": True, "x": 1})
    # files as other tools read them
    bgr = cv2.imread(str(paths["image"]))
    assert tuple(bgr[0, 0]) == (0, 0, 255)  # cv2 holds BGR: red is last
    np.testing.assert_array_equal(cv2.imread(str(paths["depth"]), cv2.IMREAD_UNCHANGED), depth)
    rec = layout.read_frame(tmp_path, "train", "f0")
    np.testing.assert_array_equal(rec.rgb, rgb)
    np.testing.assert_array_equal(rec.depth_mm, depth)
    np.testing.assert_allclose(rec.boxes, boxes, atol=1e-3)
    assert rec.truth == {"synthetic": True, "x": 1}
    assert layout.list_frames(tmp_path, "train") == ["f0"]
    assert layout.dataset_summary(tmp_path)["train"] == {"frames": 1, "boxes": 1, "depth": 1, "truth": 1}
    assert [r.name for r in layout.iter_frames(tmp_path, "train")] == ["f0"]


def test_data_yaml(tmp_path):
    layout.write_data_yaml(tmp_path, synthetic=True)
    d = layout.read_data_yaml(tmp_path)
    assert d["nc"] == 1 and d["names"] == ["leaf"] and d["train"] == "images/train" and d["test"] == "images/test"
    assert d["synthetic"] is True
    (tmp_path / "data.yaml").write_text("just text")
    with pytest.raises(FileFormatError, match="data.yaml"):
        layout.read_data_yaml(tmp_path)
    with pytest.raises(DataNotFound, match="data.yaml"):
        layout.read_data_yaml(tmp_path / "nowhere")


def test_bad_inputs_name_the_input(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("0 0.5 0.5 0.2\n")
    with pytest.raises(FileFormatError, match=r"bad.txt:1"):
        layout.read_yolo(bad, (640, 480))
    bad.write_text("0 0.5 0.5 1.2 0.1\n")
    with pytest.raises(FileFormatError, match="normalised"):
        layout.read_yolo(bad, (640, 480))
    with pytest.raises(InvalidParameter, match="split"):
        layout.frame_paths(tmp_path, "val", "x")
    with pytest.raises(InvalidParameter, match="rgb"):
        layout.write_frame(tmp_path, "train", "x", np.zeros((4, 4), np.uint8))
    with pytest.raises(InvalidParameter, match="depth_mm"):
        layout.write_frame(tmp_path, "train", "x", np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.float32))
    (tmp_path / "d.png").write_bytes(b"not png")
    with pytest.raises(FileFormatError, match="d.png"):
        layout.read_depth_png(tmp_path / "d.png")
    with pytest.raises(DataNotFound, match="nothing"):
        list(layout.iter_frames(tmp_path / "nothing"))
    for bad in (-1, 1.5, "2"):  # -1 gave all frames but the last
        with pytest.raises(InvalidParameter, match="limit must be an integer >= 0"):
            list(layout.iter_frames(tmp_path, "train", limit=bad))


@pytest.mark.parametrize("kwargs, needle", [
    ({"depth_mm": np.zeros((4, 4), np.float32)}, "depth_mm must be an (H, W) uint16"),
    ({"boxes": [[np.nan, 0, 2, 2]]}, "boxes must be finite"),
    ({"boxes": [[1, 1, 1, 3]]}, "is empty inside a 4x4 image"),
    ({"boxes": [[0, 0, 2, 2]], "classes": [0, 1]}, "one entry per box (1), got 2"),
    ({"boxes": [[0, 0, 2, 2]], "classes": [-1]}, "whole numbers >= 0"),
    ({"boxes": np.zeros(8)}, "(N, 4) array"),
    ({"truth": {"x": object()}}, "is not JSON"),
])
def test_write_frame_checks_everything_before_writing_anything(tmp_path, kwargs, needle):
    rgb = np.zeros((4, 4, 3), np.uint8)
    kw = {"depth_mm": np.zeros((4, 4), np.uint16), **kwargs}
    with pytest.raises(InvalidParameter) as ei:
        layout.write_frame(tmp_path, "train", "f0", rgb, **kw)
    assert needle in str(ei.value)
    assert not [p for p in tmp_path.rglob("*") if p.is_file()]  # no image, depth, label or truth left
    assert layout.list_frames(tmp_path, "train") == []


@pytest.mark.parametrize("name", ["../../escape", "a/b", "", "..", "a\\b"])
def test_write_frame_names_are_stems(tmp_path, name):
    with pytest.raises(InvalidParameter, match="frame name must be a file stem"):
        layout.write_frame(tmp_path / "ds", "train", name, np.zeros((4, 4, 3), np.uint8))
    assert not tmp_path.joinpath("ds").exists() and not list(tmp_path.parent.glob("escape*"))
