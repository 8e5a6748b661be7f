"""Headless images of the parts and the assembly (matplotlib, no display needed).

Each solid is tessellated by OpenCASCADE and drawn as one shaded
``Poly3DCollection`` (all parts in one collection, so matplotlib's depth sort
works across parts).  Shading is Lambertian from a fixed light; it is a picture
for reading the design, not a photoreal render.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import numpy as np

from leafkit.cad import assembly as _assembly
from leafkit.cad.params import EndEffector
from leafkit.cad.parts import BOUGHT, PRINTABLE, TITLES, bbox, solid

LIGHT = np.array([0.4, -0.5, 0.75])


def tessellate(shape, tolerance: float = 0.3, angular_tolerance: float = 0.4) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3) and triangles (m, 3) of a cadquery Shape, mm (coarser tolerance, coarser angles too)."""
    verts, tris = shape.tessellate(tolerance, max(angular_tolerance, min(tolerance, 0.8)))
    v = np.array([[p.x, p.y, p.z] for p in verts], dtype=float)
    return v, np.array(tris, dtype=np.int64).reshape(-1, 3)


def draw(ax, items: Iterable[tuple[object, tuple[float, float, float]]], *, elev: float = 28, azim: float = -55,
         tolerance: float = 0.3, detail: int = 14, axes: bool = True) -> None:
    """Draw ``(shape, rgb)`` items on a 3-D axes, shaded, with equal scale on every axis.

    matplotlib orders polygons by their mean depth (painter's algorithm), which fails for the long
    thin triangles of large flat faces; triangles are therefore split until no edge exceeds
    1/``detail`` of the scene's size with trimesh (more detail: better ordering, slower).
    """
    import trimesh
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    polys, colors = [], []
    light = LIGHT / np.linalg.norm(LIGHT)
    meshes = [(tessellate(shape, tolerance), rgb) for shape, rgb in items]
    allv = np.concatenate([v for (v, f), _ in meshes if len(f)])
    max_edge = float(np.max(allv.max(0) - allv.min(0))) / max(int(detail), 1)
    for (v, f), rgb in meshes:
        if not len(f):
            continue
        v, f = trimesh.remesh.subdivide_to_size(v, f, max_edge=max_edge)
        tri = v[f]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        shade = 0.35 + 0.65 * np.abs(n @ light)
        colors.append(np.clip(np.asarray(rgb)[None, :] * shade[:, None], 0, 1))
        polys.append(tri)
    tri = np.concatenate(polys)
    coll = Poly3DCollection(tri, facecolors=np.concatenate(colors), edgecolors="none", linewidths=0)
    ax.add_collection3d(coll)
    lo, hi = tri.reshape(-1, 3).min(0), tri.reshape(-1, 3).max(0)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(np.maximum(hi - lo, 1e-6))
    ax.view_init(elev=elev, azim=azim)
    if axes:
        ax.set_xlabel("x (mm)", fontsize=7)
        ax.set_ylabel("y (mm)", fontsize=7)
        ax.set_zlabel("z (mm)", fontsize=7)
        ax.tick_params(labelsize=6)
    else:
        ax.set_axis_off()


def _save(fig, path: str | Path | None):
    if path is not None:
        from leafkit.plots import savefig

        savefig(fig, path)
    return fig


def parts_figure(p: EndEffector, names: Iterable[str] | None = None, path: str | Path | None = None,
                 tolerance: float = 0.3, ncols: int = 4, detail: int = 14):
    """One panel per part in its own frame, titled with its name and bounding box."""
    from leafkit.plots import figure

    names = list(names or (PRINTABLE + BOUGHT))
    nrows = -(-len(names) // ncols)
    fig, axes = figure(nrows, ncols, figsize=(3.2 * ncols, 3.0 * nrows), subplot_kw={"projection": "3d"})
    axes = np.atleast_1d(axes).ravel()
    for ax, name in zip(axes, names):
        s = solid(name, p)
        draw(ax, [(s, _assembly.COLORS[name])], tolerance=tolerance, detail=detail, axes=False)
        bb = bbox(s)
        ax.set_title(f"{TITLES[name]}\n{bb.xlen:.0f} x {bb.ylen:.0f} x {bb.zlen:.0f} mm", fontsize=9)
    for ax in axes[len(names):]:
        ax.set_axis_off()
    return _save(fig, path)


def assembly_figure(p: EndEffector, names: Iterable[str] | None = None, path: str | Path | None = None,
                    explode: float = 0.0, title: str = "", tolerance: float = 0.4, elev: float = 24, azim: float = -60,
                    figsize=(6.5, 6.0), detail: int = 14, legend: bool = True):
    """The located parts (``explode`` mm per stack level spreads them along z), with a legend of
    which colour is which part."""
    from matplotlib.patches import Patch

    from leafkit.plots import figure

    solids = _assembly.located(p, names, explode=explode)
    fig, ax = figure(figsize=figsize, subplot_kw={"projection": "3d"})
    draw(ax, [(s, _assembly.COLORS[n]) for n, s in solids.items()], elev=elev, azim=azim, tolerance=tolerance,
         detail=detail)
    if legend:
        handles = [Patch(facecolor=_assembly.COLORS[n], edgecolor="0.3", label=n.replace("_", " ")) for n in solids]
        ax.legend(handles=handles, loc="upper left", fontsize=7, frameon=True, framealpha=0.9)
    if title:
        ax.set_title(title)
    return _save(fig, path)


def solenoid_drawing(p: EndEffector, path: str | Path | None = None):
    """Fig 2.1 stand-in: side view of the solenoid body used in the assembly, dimensioned in mm and inches."""
    from matplotlib.patches import Rectangle

    from leafkit.plots import figure

    s = p.solenoid
    fig, ax = figure(figsize=(5.5, 5.0))
    rects = [
        (-s.body_diameter / 2, 0, s.body_diameter, s.body_length, "#444"),
        (-s.bushing_diameter / 2, -s.bushing_length, s.bushing_diameter, s.bushing_length, "#777"),
        (-s.plunger_diameter / 2, -s.bushing_length - s.plunger_extension, s.plunger_diameter, s.plunger_extension, "#aaa"),
    ]
    for x, y, w, h, c in rects:
        ax.add_patch(Rectangle((x, y), w, h, facecolor=c, edgecolor="k", lw=0.8))

    def dim_v(x, y0, y1, text):
        ax.annotate("", (x, y0), (x, y1), arrowprops={"arrowstyle": "<->", "lw": 0.8})
        ax.text(x + 1.5, (y0 + y1) / 2, text, va="center", fontsize=8)

    def dim_h(y, x0, x1, text):
        ax.annotate("", (x0, y), (x1, y), arrowprops={"arrowstyle": "<->", "lw": 0.8})
        ax.text((x0 + x1) / 2, y + 1.5, text, ha="center", fontsize=8)

    inch = 25.4
    R = s.body_diameter / 2
    dim_v(R + 6, 0, s.body_length, f"{s.body_length:.1f} mm\n({s.body_length / inch:.2f} in)")
    dim_v(R + 6, -s.bushing_length, 0, f"{s.bushing_length:.1f}")
    dim_v(R + 6, -s.bushing_length - s.plunger_extension, -s.bushing_length, f"{s.plunger_extension:.1f} (retracted)")
    dim_h(s.body_length + 5, -R, R, f"Ø {s.body_diameter:.1f} mm ({s.body_diameter / inch:.2f} in)")
    dim_h(-s.bushing_length - s.plunger_extension - 6, -s.plunger_diameter / 2, s.plunger_diameter / 2,
          f"Ø {s.plunger_diameter:.1f}")
    ax.text(-R - 2, -s.bushing_length / 2, f"bushing Ø {s.bushing_diameter:.1f}", ha="right", va="center", fontsize=8)
    ax.set_xlim(-R - 30, R + 40)
    ax.set_ylim(-s.bushing_length - s.plunger_extension - 14, s.body_length + 14)
    ax.set_aspect("equal")
    ax.grid(False)
    ax.set_xlabel("mm")
    ax.set_title(f"Fig. 2.1 (ours): solenoid body as modelled\n(assumed; stroke {s.stroke:.1f} mm, {s.mass_kg:.2f} kg)",
                 fontsize=9)
    return _save(fig, path)


def save_all(p: EndEffector, out_dir: str | Path, tolerance: float = 0.4, detail: int = 14) -> dict[str, Path]:
    """Every figure of the CAD notebook as PNG under ``out_dir``; returns {name: path}."""
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    jobs = {
        "fig_2_1_solenoid.png": lambda path: solenoid_drawing(p, path),
        "parts.png": lambda path: parts_figure(p, path=path, tolerance=tolerance, detail=detail),
        "fig_2_2_punch_mechanism.png": lambda path: assembly_figure(
            p, _assembly.PUNCH_MECHANISM, path, explode=12.0, title="Fig. 2.2 (ours): punch, shaft collar, bracket, die, solenoid",
            tolerance=tolerance, elev=18, azim=-25, figsize=(5, 6), detail=detail),
        "fig_2_3_storage_exploded.png": lambda path: assembly_figure(
            p, _assembly.STORAGE, path, explode=45.0, title="Fig. 2.3 (ours): storage, exploded: lid, tray, trilobe shaft,\nbottom tray, stepper",
            tolerance=tolerance, elev=25, figsize=(6.5, 7.5), detail=detail),
        "fig_2_4_assembly.png": lambda path: assembly_figure(p, None, path, title="Fig. 2.4 (ours): the end effector, rendered", tolerance=tolerance,
                                                             detail=detail),
        "assembly_exploded.png": lambda path: assembly_figure(
            p, None, path, explode=30.0, title="end effector, exploded", tolerance=tolerance, figsize=(6, 8),
            detail=detail),
    }
    written = {}
    for name, job in jobs.items():
        fig = job(out / name)
        plt.close(fig)
        written[name] = out / name
    return written
