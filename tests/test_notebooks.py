"""Every notebook: committed clean, with a parameters cell, and executing in smoke mode.

The smoke run goes through the same runner as `make reproduce`, into a temporary reports folder,
and then every link and image of the report (index.html and each notebook page) must resolve.
"""

from __future__ import annotations

import json
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlparse

import nbformat
import pytest

from leafkit import paths, reproduce

NOTEBOOKS = reproduce.list_notebooks()


def test_there_are_notebooks():
    assert [p.stem for p in NOTEBOOKS][:1] == ["01_sizing"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_clean_with_parameters(path):
    nb = nbformat.read(path, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(not c.get("outputs") and not c.get("execution_count") for c in code), "strip outputs"
    tagged = [c for c in code if "parameters" in c.metadata.get("tags", [])]
    assert len(tagged) == 1, "exactly one cell tagged 'parameters'"
    assert "mode = " in tagged[0].source
    assert nb.metadata.get("leafkit", {}).get("figures") is not None, "metadata.leafkit.figures lists what it regenerates"


class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.links: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "a" and a.get("href"):
            self.links.append(a["href"])
        if tag == "img" and a.get("src"):
            self.links.append(a["src"])


def _unresolved(page: Path) -> list[str]:
    p = _Links()
    p.feed(page.read_text(encoding="utf-8"))
    bad = []
    for link in p.links:
        u = urlparse(link)
        if u.scheme in ("http", "https", "mailto", "data") or link.startswith("#"):
            continue
        target = (page.parent / unquote(u.path)).resolve()
        if not target.exists():
            bad.append(link)
    return bad


@pytest.fixture(scope="module")
def smoke_reports(tmp_path_factory):
    out = tmp_path_factory.mktemp("reports")
    gen = tmp_path_factory.mktemp("generated")
    with reproduce.environ({"LEAFKIT_REPORTS": str(out), "LEAFKIT_GENERATED": str(gen),
                            "LEAFKIT_CAD_OUT": str(out / "cad_out")}):
        results = reproduce.run(mode="smoke", out_dir=out, timeout_s=600, progress=False)
    return out, results


def test_every_notebook_runs_in_smoke_mode(smoke_reports):
    out, results = smoke_reports
    failed = [f"{r.name} (cell {r.failed_cell}: {r.error})" for r in results if not r.ok]
    assert not failed, "notebooks failed in smoke mode: " + "; ".join(failed)
    assert {r.name for r in results} == {p.stem for p in NOTEBOOKS}
    for r in results:
        assert (out / f"{r.name}.html").stat().st_size > 1000
        assert (out / f"{r.name}.ipynb").exists()
    status = json.loads((out / "status.json").read_text())
    assert all(status[p.stem]["mode"] == "smoke" for p in NOTEBOOKS)


def test_report_links_and_images_resolve(smoke_reports):
    out, _ = smoke_reports
    pages = [out / "index.html"] + sorted(out.glob("*.html"))
    broken = {str(p.name): _unresolved(p) for p in pages}
    broken = {k: v for k, v in broken.items() if v}
    assert not broken, f"unresolved links: {broken}"
    index = (out / "index.html").read_text()
    for p in NOTEBOOKS:
        assert f'href="{p.stem}.html"' in index
    # every item of the figure map appears, reproducible or with its reason
    for row in reproduce.load_figure_map():
        assert row["item"].replace("&", "&amp;") in index


def test_sizing_notebook_numbers(smoke_reports):
    out, _ = smoke_reports
    d = json.loads((out / "sizing" / "sizing.json").read_text())
    assert 42.9 < d["punch_force_N"] < 43.0 and d["steps_per_sample"] == 10
    assert (out / "sizing" / "force_sensitivity.png").stat().st_size > 10_000


def test_what_the_notebooks_wrote_in_smoke_mode(smoke_reports):
    """Each notebook's metrics against an independent figure: the thesis's own numbers, the synthetic
    truth, the design's parameters, what the fault campaign must never do."""
    import numpy as np

    from leafkit.cad import params as cad_params
    from leafkit.camera import CameraRig

    out, _ = smoke_reports

    def read(rel):
        return json.loads((out / rel).read_text())

    # 06: Table 5.1 as the thesis prints it (RMSE 6.53), the conclusion's 6.5535 named as a discrepancy
    t = read("field_evaluation/metrics.json")["table_5_1"]
    assert t["n"] == 46 and t["n_leaves"] == 24 and round(t["rmse_deg"], 2) == 6.53 and t["synthetic"] is False
    assert t["thesis"]["rmse_conclusion_deg"] == 6.5535 and any("6.5535" in d for d in t["discrepancies"])
    field = read("field_evaluation/metrics.json")
    assert field["synthetic"] is True and 0 <= field["rmse_deg_truth_boxes"] <= 4.0
    # pairing each part only with its leaf's heaviest angles can only do as well or worse
    assert field["rmse_deg_truth_boxes_heaviest"] >= field["rmse_deg_truth_boxes"] - 1e-9
    # 03: the thesis's matrices written beside the report are the ones leafkit's rig is built from
    mats = read("calibration/thesis_camera_matrices.json")
    rig = CameraRig.thesis_d435i()
    assert np.allclose(mats["P2"], rig.color.K) and np.allclose(mats["T_depth_to_color_restored"], rig.T_depth_to_color)
    assert mats["D1_known"]["k1"] is None and mats["D1_known"]["k3"] == 0.35058193751798555  # the truncated D1
    # 03: the calibrated colour camera is the synthetic camera it imaged (the thesis's P2), within 0.5 %
    cal = read("calibration/metrics.json")["intrinsics"]
    cam = CameraRig.thesis_d435i().color
    assert abs(cal["fx"] / cam.fx - 1) < 0.005 and abs(cal["fy"] / cam.fy - 1) < 0.005
    assert abs(cal["cx"] - cam.cx) < 2 and abs(cal["cy"] - cam.cy) < 2 and cal["rms_px"] < 0.2
    assert all(cal["checks"].values())
    # 03b: the depth noise measured on the rendered plane follows the model it was drawn from
    for row in read("synthetic/metrics.json")["depth_noise"]:
        assert abs(row["rms_measured_mm"] / row["rms_model_mm"] - 1) < 0.15, row
    # 02: every part is one valid solid, printable but for the two bought ones; the tray spans the design's radius
    cad = read("cad/metrics.json")
    assert all(p["valid"] and p["solids"] == 1 for p in cad["parts"].values())
    assert {n for n, p in cad["parts"].items() if not p["printable"]} == {"solenoid", "stepper"}
    radius = float(cad_params.load().tray.radius)
    assert np.allclose(cad["parts"]["tray"]["bbox_mm"][:2], 2 * radius, atol=1e-3)
    # 07: the fault campaign lost, duplicated or double-punched nothing, though faults were injected
    fc = read("device/fault_campaign.json")
    tot = fc["totals"]
    assert tot["stored"] == tot["samples"] == fc["runs"] * fc["samples_per_run"]
    assert tot["lost"] == tot["duplicated"] == tot["double_punches"] == tot["phantom"] == 0
    assert sum(fc["faults_injected"].values()) > 0
    # 05: the fusion's figures are on synthetic frames, and the time per frame was measured
    fu = read("fusion/metrics.json")
    assert fu["synthetic"] is True and fu["ms_per_frame_median"] > 0 and fu["boxes_per_frame"] >= 1


def test_paths_defaults_point_into_the_checkout():
    root = paths.repo_root()
    assert (root / "leafkit" / "paths.py").exists()
    assert paths.notebooks_dir() == root / "notebooks"
