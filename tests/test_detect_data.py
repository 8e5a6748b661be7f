"""YOLO layout reading, letterboxing and the Table 3.1 augmentations."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from leafkit.detect.data import (
    Augment,
    YoloDataset,
    boxes_from_letterbox,
    boxes_to_letterbox,
    letterbox,
    read_labels,
)
from leafkit.detect.toy import make_shapes_dataset
from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return make_shapes_dataset(tmp_path_factory.mktemp("toy"), n_train=6, n_test=3, seed=1)


@settings(max_examples=30, deadline=None)
@given(w=st.integers(20, 300), h=st.integers(20, 300), size=st.sampled_from([64, 96, 320]), seed=st.integers(0, 999))
def test_letterbox_round_trip_of_boxes(w, h, size, seed):
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    out, r, pad = letterbox(img, size)
    assert out.shape == (size, size, 3)
    assert r == pytest.approx(min(size / w, size / h))
    xy = rng.uniform(0, [w, h], (5, 2))
    boxes = np.concatenate([xy, xy + 5], 1)
    np.testing.assert_allclose(boxes_from_letterbox(boxes_to_letterbox(boxes, r, pad), r, pad), boxes, atol=1e-9)
    # The image content sits where the box map says: its corners map into the non-grey region.
    x0, y0 = boxes_to_letterbox(np.array([[0, 0, w, h]]), r, pad)[0, :2]
    assert pad == (pytest.approx(x0), pytest.approx(y0))


def test_letterbox_places_a_marked_pixel_where_boxes_map_it():
    img = np.zeros((100, 200, 3), np.uint8)
    img[40:60, 100:140] = 255  # a white rectangle at xyxy (100, 40, 140, 60)
    out, r, pad = letterbox(img, 64)
    ys, xs = np.nonzero(out[..., 0] > 127)
    got = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)
    np.testing.assert_allclose(got, boxes_to_letterbox(np.array([[100, 40, 140, 60]]), r, pad)[0], atol=1.0)


def _white_box_image(size, box):
    img = np.zeros((size, size, 3), np.uint8)
    x1, y1, x2, y2 = (int(v) for v in box)
    img[y1:y2, x1:x2] = 200
    return img


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_augmentation_keeps_boxes_on_their_pixels(seed):
    """Augment an image whose only content is a bright rectangle; the box must follow the pixels."""
    rng = np.random.default_rng(seed)
    size = 128
    x1, y1 = rng.integers(20, 70, 2)
    box = np.array([[x1, y1, x1 + rng.integers(15, 40), y1 + rng.integers(15, 40)]], float)
    img = _white_box_image(size, box[0])
    aug = Augment(brightness=0.18, translate=0.12, scale=0.16, flip=0.5)
    out, boxes, keep = aug(img, box, np.random.default_rng(seed))
    assert out.shape == img.shape and out.dtype == np.uint8
    mask = out[..., 0] > 140  # the rectangle (200 x gain >= 164), not the grey 114 border
    if not keep[0]:
        assert mask.sum() < 0.2 * (box[0, 2] - box[0, 0]) * (box[0, 3] - box[0, 1]) + 4 * size
        return
    ys, xs = np.nonzero(mask)
    got = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)
    np.testing.assert_allclose(got, boxes[0], atol=1.6)


def test_augmentation_changes_only_value_not_hue():
    img = np.zeros((32, 32, 3), np.uint8)
    img[:] = (40, 160, 60)  # leaf green, RGB
    aug = Augment(brightness=0.18, translate=0.0, scale=0.0, flip=0.0)
    gains = []
    for s in range(20):
        out, _, _ = aug(img, np.zeros((0, 4)), np.random.default_rng(s))
        h0, s0, v0 = cv2.cvtColor(img[:1, :1], cv2.COLOR_RGB2HSV)[0, 0].astype(int)
        h1, s1, v1 = cv2.cvtColor(out[:1, :1], cv2.COLOR_RGB2HSV)[0, 0].astype(int)
        assert abs(h1 - h0) <= 1 and abs(s1 - s0) <= 3
        gains.append(v1 / v0)
    assert 1 - 0.18 - 0.01 <= min(gains) < 0.95 and 1.05 < max(gains) <= 1 + 0.18 + 0.01


def test_flip_probability_and_box_mirror():
    box = np.array([[10.0, 20, 30, 40]])
    img = _white_box_image(64, box[0])
    flips = 0
    for s in range(200):
        _, b, _ = Augment(0, 0, 0, 0.5)(img, box, np.random.default_rng(s))
        if b[0, 0] != 10.0:
            np.testing.assert_allclose(b[0], [34, 20, 54, 40])
            flips += 1
    assert 70 < flips < 130


def test_dataset_reads_layout_and_batches(toy):
    ds = YoloDataset(toy, "train", img_size=96)
    assert len(ds) == 6 and ds.names == ["leaf"]
    img = ds.image(0)
    assert img.shape == (96, 128, 3)
    cls, norm = read_labels(toy / "labels" / "train" / (ds.files[0].stem + ".txt"))
    gt = ds.gt_boxes(0)
    np.testing.assert_allclose((gt[:, 0] + gt[:, 2]) / 2 / 128, norm[:, 0], atol=1e-6)
    x, t, idx = next(ds.batches(4))
    assert x.shape == (4, 3, 96, 96) and 0 <= float(x.min()) and float(x.max()) <= 1
    assert t.shape[1] == 6 and set(t[:, 0].long().tolist()) <= {0, 1, 2, 3}
    n0 = len(ds.gt_boxes(0))
    r = 96 / 128
    np.testing.assert_allclose(t[t[:, 0] == 0, 4].numpy(), norm[:, 2] * 128 * r / 96, atol=1e-5)
    assert (t[:, 0] == 0).sum() == n0


def test_missing_folder_and_wrong_layout(tmp_path, toy):
    with pytest.raises(DataNotFound, match="nowhere"):
        YoloDataset(tmp_path / "nowhere")
    (tmp_path / "flat").mkdir()
    cv2.imwrite(str(tmp_path / "flat" / "a.png"), np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(FileFormatError, match=r"images[/\\]train"):
        YoloDataset(tmp_path / "flat")
    (tmp_path / "nolabels" / "images" / "train").mkdir(parents=True)
    with pytest.raises(FileFormatError, match=r"labels[/\\]train"):
        YoloDataset(tmp_path / "nolabels")


def test_malformed_label_names_file_and_line(tmp_path):
    bad = tmp_path / "x.txt"
    bad.write_text("0 0.5 0.5 0.2 0.2\n0 0.5 0.5 1.2\n")
    with pytest.raises(FileFormatError, match=r"x\.txt:2"):
        read_labels(bad)
    bad.write_text("0 0.5 0.5 1.5 0.2\n")
    with pytest.raises(FileFormatError, match="normalised"):
        read_labels(bad)
    assert read_labels(tmp_path / "absent.txt")[1].shape == (0, 4)


def test_augment_rejects_out_of_range():
    with pytest.raises(InvalidParameter, match="brightness"):
        Augment(brightness=1.5)


def _export(root, splits=("train", "test"), sizes=((128, 72), (48, 80)), labels="0 0.5 0.5 0.25 0.25\n"):
    """A small dataset the way labelling tools export one: mixed sizes, .jpg/.JPG/.png."""
    for split in splits:
        (root / "images" / split).mkdir(parents=True)
        (root / "labels" / split).mkdir(parents=True)
        for k, (w, h) in enumerate(sizes):
            cv2.imwrite(str(root / "images" / split / f"im{k}{('.jpg', '.JPG', '.png')[k % 3]}"),
                        np.full((h, w, 3), 90, np.uint8))
            (root / "labels" / split / f"im{k}.txt").write_text(labels)
    return root


def test_exported_label_quirks_are_read_or_named_by_line(tmp_path):
    lab = tmp_path / "a.txt"
    lab.write_bytes(b"\xef\xbb\xbf0 0.5 0.5 0.2 0.2\r\n0 1.0000001 -0.0000001 0.2 0.2\r\n0 0.5 0.5 0.2 0.2\r\n\r\n")
    cls, boxes = read_labels(lab)  # byte-order mark, CRLF, rounding outside [0, 1], an exact duplicate
    assert cls.tolist() == [0, 0]
    np.testing.assert_allclose(boxes, [[0.5, 0.5, 0.2, 0.2], [1.0, 0.0, 0.2, 0.2]])
    lab.write_text("0 0.5 0.5 0.2 0.2 0.93\n")
    with pytest.raises(FileFormatError, match=r"a\.txt:1: .*sixth column"):
        read_labels(lab)
    lab.write_text("0 0.5 0.5 0.2 0.2\n2 0.5 0.5 0.2 0.2\n")
    with pytest.raises(FileFormatError, match=r"a\.txt:2: class 2, but the dataset has one class"):
        read_labels(lab, n_classes=1)
    for bad in ("0 1.01 0.5 0.2 0.2", "0 0.5 0.5 0 0.2"):
        lab.write_text(bad + "\n")
        with pytest.raises(FileFormatError, match=r"a\.txt:1: box values"):
            read_labels(lab)


def test_dataset_of_mixed_images_boxes_in_own_pixels(tmp_path):
    root = _export(tmp_path / "ds", labels="0 0.5 0.5 0.25 0.25\n0 0.95 0.5 0.2 0.2\n0 0.5 0.5 0.25 0.25\n")
    ds = YoloDataset(root, "train", 96)
    assert [p.name for p in ds.files] == ["im0.jpg", "im1.JPG"]
    np.testing.assert_allclose(ds.gt_boxes(0), [[48, 27, 80, 45], [108.8, 28.8, 128, 43.2]])  # clipped at the border
    np.testing.assert_allclose(ds.gt_boxes(1)[0], [18, 30, 30, 50])
    assert list(ds.duplicates.values()) == [1, 1]


@pytest.mark.parametrize("yaml_text, match", [
    ("train: images/train\nnames: leaf\n", "'names' must be a list"),
    ("train: images/train\nnc: 2\nnames: [leaf]\n", "'nc' is 2 but 'names' lists 1"),
    ("train: images/train\nnc: 3\nnames: [leaf, stalk, weed]\n", r"3 classes \(leaf, stalk, weed\), but leafkit's detector finds one"),
    ("train: images/train\nnames: {0: leaf, 1: stalk}\n", "2 classes"),
    # eleven classes as a mapping: keys 0..10 (not sorted as text, 10 before 2), so the class count is what is refused
    ("train: images/train\nnames: {" + ", ".join(f"{i}: c{i}" for i in range(11)) + "}\n", r"11 classes \(c0, c1, c2"),
    ("train: images/train\nnames: {0: leaf, 2: stalk}\n", "must have the keys 0, 1"),
    ("train: [images/train]\nnames: [leaf]\n", "'train' must name one image folder"),
])
def test_data_yaml_class_names_are_checked(tmp_path, yaml_text, match):
    root = _export(tmp_path / "ds")
    (root / "data.yaml").write_text(yaml_text)
    with pytest.raises(FileFormatError, match=match) as info:
        YoloDataset(root, "train", 96)
    assert "data.yaml" in str(info.value)


def test_data_yaml_names_mapping_and_synthetic_flag(tmp_path):
    from leafkit.detect.data import is_synthetic

    root = _export(tmp_path / "ds")
    (root / "data.yaml").write_text("train: images/train\nval: images/test\nnc: 1\nnames:\n  0: leaf\n")
    assert YoloDataset(root, "train", 96).names == ["leaf"]
    assert is_synthetic({}) is False and is_synthetic({"synthetic": True}) is True
    with pytest.raises(FileFormatError, match="'synthetic' must be true or false"):
        is_synthetic({"synthetic": "no"})


def test_split_folders_the_way_tools_export_them(tmp_path):
    # no data.yaml and a "val" folder: it is the test split
    root = _export(tmp_path / "val", splits=("train", "val"))
    assert YoloDataset(root, "test", 96).images_dir == root / "images" / "val"
    # "train: ../train/images" beside DIR/train/images (DIR/train/labels)
    rf = tmp_path / "rf"
    for split in ("train", "test"):
        (rf / split).mkdir(parents=True)
        (root / "images" / ("val" if split == "test" else split)).rename(rf / split / "images")
        (root / "labels" / ("val" if split == "test" else split)).rename(rf / split / "labels")
    (rf / "data.yaml").write_text("train: ../train/images\nval: ../test/images\nnc: 1\nnames: [leaf]\n")
    ds = YoloDataset(rf, "test", 96)
    assert ds.labels_dir == rf / "test" / "labels" and len(ds.gt_boxes(0)) == 1


def test_sub_folders_hidden_files_and_unpaired_labels(tmp_path):
    root = _export(tmp_path / "ds")
    sub = root / "images" / "train" / "field1"
    sub.mkdir()
    cv2.imwrite(str(sub / "im0.png"), np.full((40, 40, 3), 90, np.uint8))
    (root / "labels" / "train" / "field1").mkdir()
    (root / "labels" / "train" / "field1" / "im0.txt").write_text("0 0.25 0.25 0.5 0.5\n")
    (root / "images" / "train" / "._im0.jpg").write_bytes(b"\x00\x05\x16\x07 macOS metadata")
    ds = YoloDataset(root, "train", 96)
    assert [str(p.relative_to(ds.images_dir)) for p in ds.files] == [str(Path("field1") / "im0.png"), "im0.jpg", "im1.JPG"]
    np.testing.assert_allclose(ds.gt_boxes(0), [[0, 0, 20, 20]])
    for lab in (root / "labels" / "test").glob("*.txt"):
        lab.rename(lab.with_name(lab.stem + ".jpg.txt"))
    with pytest.raises(FileFormatError, match=r"none of the 2 images .* has its label file.*im0\.jpg\.txt"):
        YoloDataset(root, "test", 96)


def test_segmentation_polygon_label_is_named(tmp_path):
    lab = tmp_path / "seg.txt"
    lab.write_text("0 0.1 0.1 0.5 0.1 0.5 0.5\n")
    with pytest.raises(FileFormatError, match=r"seg\.txt:1: .*segmentation label"):
        read_labels(lab)
