"""PLY/PCD round trips (open3d underneath) and the reference-leaf text format."""

from __future__ import annotations

import numpy as np
import pytest

from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter
from leafkit.io.pointclouds import read_point_cloud, read_reference_leaf, write_point_cloud
from leafkit.io.pointclouds import reference_leaves as list_reference_leaves


def _cloud(seed: int, n: int):
    """n random points, unit normals and colours in [0, 1]."""
    rng = np.random.default_rng(seed)
    P = rng.normal(0, 1, (n, 3))
    N = rng.normal(0, 1, (n, 3))
    return P, N / np.linalg.norm(N, axis=1, keepdims=True), rng.uniform(0, 1, (n, 3))


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
@pytest.mark.parametrize("binary", [True, False])
def test_round_trip(tmp_path, suffix, binary):
    P, N, C = _cloud(0, 50)
    path = write_point_cloud(tmp_path / f"c{suffix}", P, N, C, binary=binary)
    pc = read_point_cloud(path)
    tol = 1e-6 if not binary else 1e-12
    assert np.allclose(pc.points, P, atol=max(tol, 1e-6))
    assert np.allclose(pc.normals, N, atol=1e-5)
    assert np.allclose(pc.colors, C, atol=1 / 255 + 1e-6)  # stored as 8-bit colour
    only = read_point_cloud(write_point_cloud(tmp_path / f"p{suffix}", P, binary=binary))
    assert only.normals is None and only.colors is None and len(only) == 50


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
@pytest.mark.parametrize("binary", [True, False])
def test_written_files_read_by_open3d(tmp_path, suffix, binary):
    """What leafkit writes (its own PLY writer, open3d's for PCD) as open3d's own reader sees it:
    points, normals and colours, not only leafkit reading itself back."""
    o3d = pytest.importorskip("open3d")
    P, N, C = _cloud(1, 40)
    path = write_point_cloud(tmp_path / f"c{suffix}", P, N, C, binary=binary)
    pc = o3d.io.read_point_cloud(str(path))
    assert pc.has_normals() and pc.has_colors()
    assert np.allclose(np.asarray(pc.points), P, atol=1e-6)
    assert np.allclose(np.asarray(pc.normals), N, atol=1e-5)
    assert np.allclose(np.asarray(pc.colors), C, atol=1 / 255 + 1e-6)


def test_errors_name_the_file(tmp_path):
    with pytest.raises(DataNotFound, match="nope.ply"):
        read_point_cloud(tmp_path / "nope.ply")
    bad = tmp_path / "bad.ply"
    bad.write_text("not a ply file\n" * 30)
    with pytest.raises(FileFormatError, match="bad.ply"):
        read_point_cloud(bad)
    with pytest.raises(InvalidParameter, match=r"\.xyz"):
        write_point_cloud(tmp_path / "c.xyz", np.zeros((2, 3)))
    with pytest.raises(InvalidParameter, match="normals"):
        write_point_cloud(tmp_path / "c.ply", np.zeros((2, 3)), normals=np.zeros((3, 3)))
    txt = tmp_path / "leaf.txt"
    txt.write_text("1,2\n3,4\n")
    with pytest.raises(FileFormatError, match="columns"):
        read_reference_leaf(txt)


def test_reference_leaf_format(tmp_path):
    txt = tmp_path / "leaf.txt"
    txt.write_text("10,20,30,0,0,2,0.5,0.5,0.5,0.1\n11,20,30,0,1,0,0.1,0.2,0.3,0.2\n")
    pc = read_reference_leaf(txt)
    assert np.allclose(pc.points, [[0.01, 0.02, 0.03], [0.011, 0.02, 0.03]])  # mm -> m
    assert np.allclose(pc.normals, [[0, 0, 1], [0, 1, 0]])  # unit length
    assert pc.colors.shape == (2, 3) and pc.extra.shape == (2, 1)


def test_real_reference_leaves(reference_leaves):
    soy = list_reference_leaves("soybean")
    beet = list_reference_leaves("sugarbeet")
    assert len(soy) == 4 and len(beet) == 4
    for f in soy:
        pc = read_reference_leaf(f)
        assert 3000 <= len(pc) <= 6000 and pc.normals is not None
        ext = np.ptp(pc.points, axis=0).max()
        assert 0.03 <= ext <= 0.11  # 30-100 mm leaves, now in metres
    assert read_reference_leaf(beet[0]).normals is None


def test_missing_reference_folder(monkeypatch, tmp_path):
    monkeypatch.setenv("LEAFKIT_REFERENCE_LEAVES", str(tmp_path / "absent"))
    with pytest.raises(DataNotFound, match="absent"):
        list_reference_leaves()


def test_ply_colour_channels_of_mixed_types_are_each_scaled_by_their_own(tmp_path):
    """uchar red beside float green and blue (0..1): red / 255, the floats as they are; red's type had
    scaled all three."""
    path = tmp_path / "mixed.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
                    "property uchar red\nproperty float green\nproperty float blue\nend_header\n"
                    "0 0 0 255 0.5 0.25\n1 1 1 51 1.0 0.0\n")
    pc = read_point_cloud(path)
    np.testing.assert_allclose(pc.colors, [[1.0, 0.5, 0.25], [0.2, 1.0, 0.0]])
