"""Headless renders of the CAD model: the tessellation is the solid's surface, the images are not blank."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("cadquery")
trimesh = pytest.importorskip("trimesh")

from leafkit import cad  # noqa: E402
from leafkit.cad import render  # noqa: E402


@pytest.fixture(scope="module")
def p():
    return cad.load()


@pytest.mark.parametrize("name", ["tray", "bracket", "shaft"])
def test_tessellation_encloses_the_solid(p, name):
    v, f = render.tessellate(cad.solid(name, p), tolerance=0.2)
    mesh = trimesh.Trimesh(v, f, process=True)
    assert mesh.is_watertight and mesh.volume > 0  # outward triangles, so the shading normals are right
    assert mesh.volume == pytest.approx(cad.solid(name, p).Volume(), rel=5e-2)  # coarse, for pictures


def test_figures_are_drawn(p, tmp_path):
    import matplotlib.image as mpimg
    import matplotlib.pyplot as plt

    fig = render.assembly_figure(p, ["tray", "shaft", "lid"], tmp_path / "a.png", explode=20.0, tolerance=1.0, detail=4)
    plt.close(fig)
    fig = render.parts_figure(p, ["die", "collar"], tmp_path / "p.png", tolerance=1.0, ncols=2, detail=3)
    assert [ax.get_title().split("\n")[0] for ax in fig.axes] == ["die / cutting plate", "shaft collar"]
    assert fig.axes[0].get_title().split("\n")[1] == "28 x 66 x 4 mm"  # measured box in the title
    plt.close(fig)
    fig = render.solenoid_drawing(p, tmp_path / "s.png")
    plt.close(fig)
    for name in ("a.png", "p.png", "s.png"):
        img = mpimg.imread(tmp_path / name)
        assert img.shape[0] > 200 and img.shape[1] > 200
        assert np.std(img[..., :3]) > 0.05  # something was drawn
    # the solenoid drawing is dimensioned with the modelled body
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert any(f"{p.solenoid.body_diameter:.1f}" in t for t in texts)


def test_rendering_does_not_change_measured_sizes(p):
    from leafkit.cad import assembly

    for name in cad.BUILDERS:  # leave coarse meshes on every cached solid
        render.tessellate(assembly.located(p, [name])[name], tolerance=2.0)
    lo, hi = assembly.bounding_box(p)
    assert np.subtract(hi, lo) == pytest.approx(p.envelope_estimate(), abs=1e-6)
