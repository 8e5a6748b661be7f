"""What the review of notebooks 01, 02, 03, 06 and 07 fixed, checked without running them whole.

* A bad value in a notebook's parameters cell stops the notebook in the cell right after it, with
  one InvalidParameter line that names the parameter (a student's typo in ``mode`` used to end in
  ``KeyError: 'fast'``; a bad board size or threshold ran on into a traceback from deep inside
  OpenCV or numpy).  Only the parameters cell and that setup cell are executed here.
* ``plots.mark_synthetic`` takes the corner for its stamp, so that the stamp hides no data
  (notebook 07's fault bars, notebook 01's histogram).
"""

from __future__ import annotations

import re
from pathlib import Path

import nbformat
import pytest

from leafkit import paths, plots
from leafkit.errors import InvalidParameter

ANSI = re.compile(r"\x1b\[[0-9;]*m")

# notebook -> one bad value a student might type, and what the message must name
BAD_VALUES = {
    "01_sizing": ({"holes": 7}, "holes=7"),
    "02_end_effector_cad": ({"infill": 1.5}, "infill"),
    "03_calibration": ({"board_cols": 2}, "board_cols"),
    "06_field_evaluation": ({"iou_threshold": 50}, "iou_threshold"),
    "07_end_effector_control": ({"seed": -1}, "seed"),
}


def _run_setup(name: str, parameters: dict, tmp_path, monkeypatch):
    """Execute the parameters cell and the setup cell after it; return the error output or None."""
    papermill = pytest.importorskip("papermill")
    nb = nbformat.read(paths.repo_root() / "notebooks" / f"{name}.ipynb", as_version=4)
    code = [i for i, c in enumerate(nb.cells) if c.cell_type == "code"]
    p = next(i for i in code if "parameters" in nb.cells[i].metadata.get("tags", []))
    setup = next(i for i in code if i > p)
    nb.cells = nb.cells[: setup + 1]
    src, dst = tmp_path / "in.ipynb", tmp_path / "out.ipynb"
    nbformat.write(nb, src)
    monkeypatch.setenv("LEAFKIT_REPORTS", str(tmp_path / "reports"))
    monkeypatch.setenv("LEAFKIT_GENERATED", str(tmp_path / "generated"))
    monkeypatch.setenv("LEAFKIT_CAD_OUT", str(tmp_path / "cad_out"))
    try:
        papermill.execute_notebook(str(src), str(dst), parameters=parameters, progress_bar=False,
                                   kernel_name="python3", cwd=str(paths.repo_root() / "notebooks"))
    except papermill.PapermillExecutionError:
        pass
    done = nbformat.read(dst, as_version=4)
    errors = [(i, o) for i, c in enumerate(done.cells) if c.cell_type == "code"
              for o in c.get("outputs", []) if o.output_type == "error"]
    return errors, done


@pytest.mark.parametrize("name", sorted(BAD_VALUES))
@pytest.mark.parametrize("case", ["mode", "value"])
def test_bad_parameter_stops_in_the_setup_cell_with_one_line(name, case, tmp_path, monkeypatch):
    if case == "mode":
        parameters, names = {"mode": "fast"}, "mode must be one of smoke, quick, thesis, got 'fast'"
    else:
        parameters, names = BAD_VALUES[name]
        parameters = {"mode": "smoke", **parameters}
    errors, done = _run_setup(name, parameters, tmp_path, monkeypatch)
    assert errors, f"{name}: {parameters} was accepted by the setup cell"
    (index, err), = errors
    code = [i for i, c in enumerate(done.cells) if c.cell_type == "code"]
    assert index == code[-1], "the error comes from the setup cell right after the parameters"
    assert err.ename == "InvalidParameter", (err.ename, err.evalue)
    assert err.evalue.startswith("parameters cell: ") and names in err.evalue, err.evalue
    text = ANSI.sub("", "\n".join(err.traceback))
    assert len(text.splitlines()) < 20, "a short traceback: the setup cell only, not the library's frames"


def test_mark_synthetic_corners():
    import matplotlib

    matplotlib.use("Agg")
    fig, axes = plots.figure(1, 5)
    for ax, loc in zip(axes, [None, *plots.STAMP_CORNERS]):
        plots.mark_synthetic(ax) if loc is None else plots.mark_synthetic(ax, loc=loc)
    (t0,), *rest = [ax.texts for ax in axes]
    assert t0.get_position() == (0.99, 0.01) and t0.get_ha() == "right" and t0.get_va() == "bottom"
    for (t,), (loc, (x, y, ha, va)) in zip(rest, plots.STAMP_CORNERS.items()):
        assert t.get_text() == plots.SYNTHETIC_LABEL
        assert (t.get_position(), t.get_ha(), t.get_va()) == ((x, y), ha, va), loc


def test_mark_synthetic_refuses_an_unknown_corner():
    import matplotlib

    matplotlib.use("Agg")
    fig, ax = plots.figure()
    with pytest.raises(InvalidParameter, match="loc must be one of lower right, lower left, upper right, upper left, got 'top'"):
        plots.mark_synthetic(ax, loc="top")
    assert not ax.texts


def test_a_leafkit_error_in_ipython_shows_one_line_not_a_traceback(capsys):
    from IPython.core.interactiveshell import InteractiveShell

    shell = InteractiveShell.instance()
    shell.run_cell("from leafkit.errors import InvalidParameter\n"
                   "def deep():\n    raise InvalidParameter('holes must be one of 10, 20, got 7')\n"
                   "deep()")
    out = capsys.readouterr().out.strip().splitlines()
    assert out == ["InvalidParameter: holes must be one of 10, 20, got 7"]
    # any other error keeps IPython's full traceback
    shell.run_cell("def deep():\n    raise ValueError('a bug')\ndeep()")
    other = re.sub(r"\x1b\[[0-9;]*m", "", capsys.readouterr().out)
    assert "ValueError: a bug" in other and "deep()" in other and len(other.splitlines()) > 5


# Notebooks 04 and 05 (review of chapter 3 and 4.3-4.5): the same one-line check in their setup cells.
# notebook -> bad values a student might type, and what the message must name
BAD_VALUES_04_05 = {
    "04_detection_training": [({"mode": "fast"}, "mode must be one of smoke, quick, thesis, got 'fast'"),
                              ({"seed": -1}, "seed must be an integer >= 0, got -1")],
    "03b_synthetic_scenes": [({"mode": "fast"}, "mode must be one of smoke, quick, thesis, got 'fast'"),
                             ({"seed": -1}, "seed must be an integer >= 0, got -1")],
    "05_fusion": [({"mode": "fast"}, "mode must be one of smoke, quick, thesis, got 'fast'"),
                  ({"seed": 7.5}, "seed must be an integer >= 0, got 7.5"),
                  ({"n_boxes": 0}, "n_boxes must be an integer from 1 to 6, got 0"),
                  ({"n_boxes": 12}, "n_boxes must be an integer from 1 to 6, got 12")],
}


@pytest.mark.parametrize("name, parameters, names",
                         [(n, p, m) for n, cases in sorted(BAD_VALUES_04_05.items()) for p, m in cases])
def test_bad_parameter_in_04_05_stops_in_the_setup_cell_with_one_line(name, parameters, names, tmp_path, monkeypatch):
    errors, done = _run_setup(name, {"mode": "smoke", **parameters}, tmp_path, monkeypatch)
    assert errors, f"{name}: {parameters} was accepted by the setup cell"
    (index, err), = errors
    code = [i for i, c in enumerate(done.cells) if c.cell_type == "code"]
    assert index == code[-1], "the error comes from the setup cell right after the parameters"
    assert err.ename == "InvalidParameter", (err.ename, err.evalue)
    assert err.evalue == f"parameters cell: {names}", err.evalue
    text = ANSI.sub("", "\n".join(err.traceback))
    assert len(text.splitlines()) < 20, "a short traceback: the setup cell only, not the library's frames"


@pytest.mark.parametrize("name, parameters", [("04_detection_training", {"seed": 3.0}),
                                              ("05_fusion", {"seed": 7.0, "n_boxes": 2.0}),
                                              ("01_sizing", {"seed": 3.0, "holes": 20.0}),
                                              ("03_calibration", {"seed": 1.0, "board_cols": 9.0}),
                                              ("06_field_evaluation", {"seed": 2021.0}),
                                              ("07_end_effector_control", {"seed": 2.0})])
def test_whole_number_floats_in_04_05_go_on_as_integers(name, parameters, tmp_path, monkeypatch):
    """``seed = 7.0`` is accepted, and the notebook goes on with 7 (range(seed, ...) and [:n_boxes] need ints;
    numpy's default_rng(3.0) is a TypeError).  The other notebooks' setup cells do the same."""
    papermill = pytest.importorskip("papermill")
    nb = nbformat.read(paths.repo_root() / "notebooks" / f"{name}.ipynb", as_version=4)
    code = [i for i, c in enumerate(nb.cells) if c.cell_type == "code"]
    p = next(i for i in code if "parameters" in nb.cells[i].metadata.get("tags", []))
    setup = next(i for i in code if i > p)
    nb.cells = nb.cells[: setup + 1] + [nbformat.v4.new_code_cell(
        f"print({{k: type(v).__name__ for k, v in {{k: globals()[k] for k in {sorted(parameters)!r}}}.items()}})")]
    src, dst = tmp_path / "in.ipynb", tmp_path / "out.ipynb"
    nbformat.write(nb, src)
    monkeypatch.setenv("LEAFKIT_REPORTS", str(tmp_path / "reports"))
    monkeypatch.setenv("LEAFKIT_GENERATED", str(tmp_path / "generated"))
    papermill.execute_notebook(str(src), str(dst), parameters={"mode": "smoke", **parameters}, progress_bar=False,
                               kernel_name="python3", cwd=str(paths.repo_root() / "notebooks"))
    out = nbformat.read(dst, as_version=4).cells[-1].outputs[0].text.strip()
    assert out == repr({k: "int" for k in sorted(parameters)}), out


@pytest.mark.parametrize("path", sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb")),
                         ids=lambda p: p.stem)
def test_papermill_sees_every_parameter_of_the_parameters_cell(path):
    # papermill skips a line with two '=' (a '>=' in its comment, or a, b = 1, 2): it warns "Unable to parse
    # line" and "Passed unknown parameter" at every run, and `papermill --help-notebook` does not list it
    import ast

    import papermill

    nb = nbformat.read(path, as_version=4)
    cell = next(c for c in nb.cells if "parameters" in c.metadata.get("tags", []))
    assigned = [t.id for node in ast.parse(cell.source).body if isinstance(node, ast.Assign)
                for t in node.targets if isinstance(t, ast.Name)]
    assert assigned and len(assigned) == sum(isinstance(n, ast.Assign) for n in ast.parse(cell.source).body)
    assert set(papermill.inspect_notebook(str(path))) == set(assigned)


def test_choice_and_parameters_cell():
    from leafkit.errors import InvalidParameter, choice, number, parameters_cell

    assert choice("mode", "quick", {"smoke": 1, "quick": 2}) == "quick"
    for bad in ("fast", ["quick"], None):
        with pytest.raises(InvalidParameter, match=r"^mode must be one of smoke, quick, got "):
            choice("mode", bad, {"smoke": 1, "quick": 2})
    with pytest.raises(InvalidParameter, match=r"^parameters cell: seed must be"):
        with parameters_cell():
            number("seed", -1, 0, integer=True)
    with pytest.raises(ZeroDivisionError):  # not a leafkit error: left as it is
        with parameters_cell():
            raise ZeroDivisionError("a bug")
