"""Chapter 2 sizing against the thesis's own numbers, and the CLI's handling of bad input."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from leafkit import sizing, units
from leafkit.cli import main
from leafkit.errors import InvalidParameter


def test_punch_force_matches_thesis_both_ways():
    f = sizing.punch_force()
    assert f == pytest.approx(math.pi * 0.020 * 127.82e-6 * 5.35e6)
    assert 42.96 < f < 42.98  # with pi
    f314 = sizing.punch_force(pi=3.14)
    assert abs(f314 - 42.95) < 0.006  # thesis: 42.95 N (42.945 rounded half up)
    assert units.n_to_ozf(f314) == pytest.approx(154.47, abs=0.01)  # thesis: 154.47 oz


def test_ozf_conversion_round_trip():
    assert units.ozf_to_n(units.n_to_ozf(12.3)) == pytest.approx(12.3)
    assert units.ozf_to_n(16) == pytest.approx(4.4482216, rel=1e-6)  # 1 lbf


def test_tray_torque_thesis():
    m = sizing.tray_torque()
    assert m == pytest.approx(2 / 3 * 0.492 * 0.71 * 9.80665 * 0.1)
    assert round(m, 2) == 0.23 and 0.225 < m < 0.230  # thesis prints 0.22 (truncated)
    # linear in each argument
    assert sizing.tray_torque(0.492, 1.42, 0.1) == pytest.approx(2 * m)


def test_indexing_thesis_and_refusal():
    idx = sizing.stepper_indexing(20, 1.8)
    assert idx.degrees_per_sample == 18 and idx.steps_per_sample == 10
    assert sizing.stepper_indexing(25, 1.8).steps_per_sample == 8
    with pytest.raises(InvalidParameter, match="holes=24"):
        sizing.stepper_indexing(24, 1.8)
    with pytest.raises(InvalidParameter, match="holes"):
        sizing.stepper_indexing(0)


def test_microstepping_allows_more_hole_counts():
    idx = sizing.stepper_indexing(16, 1.8, microsteps=2)  # 22.5 deg = 25 half steps
    assert idx.steps_per_sample == 25


def test_component_choice_reproduces_thesis_choices_and_margins():
    r = sizing.size()
    assert r.solenoid.component.source == "thesis"
    assert units.n_to_ozf(r.solenoid.component.rating) == pytest.approx(191)
    assert r.solenoid.margin == pytest.approx(191 / units.n_to_ozf(r.punch_force_N))
    assert r.solenoid.margin > 1
    assert r.stepper.component.rating == pytest.approx(0.46)
    assert r.stepper.margin == pytest.approx(0.46 / r.tray_torque_Nm) and r.stepper.margin > 1
    # cheaper parts were considered and rejected for falling short of the minimum margin
    assert all(m < sizing.STEPPER_MIN_MARGIN for _, m in r.stepper.rejected)
    assert r.stepper.rejected, "the 0.40 N m stepper should have been rejected"


def test_no_component_is_reported_not_invented():
    inputs = sizing.SizingInputs(leaf_thickness_m=400e-6)  # a thick leaf: ~134 N
    r = sizing.size(inputs)
    assert r.solenoid.component is None
    assert math.isnan(r.solenoid.margin)


def test_sensitivity_covers_every_table_cell():
    df = sizing.force_sensitivity()
    assert len(df) == 18 * 3
    hi = df.force_N.max()
    assert hi == pytest.approx(sizing.punch_force(0.02, (127.82 + 9.12) * 1e-6, 7.13e6))
    assert df.force_N.min() == pytest.approx(sizing.punch_force(0.02, (127.82 - 9.12) * 1e-6, 3.59e6))


def test_table_2_2_total_average_matches_thesis():
    t = sizing.load_table_2_2()
    assert t.to_numpy().shape == (6, 3)
    assert round(float(t.to_numpy().mean()), 2) == 5.35


def test_monte_carlo_probability_is_consistent():
    cap = units.ozf_to_n(191)
    mc = sizing.force_monte_carlo(cap, n=20000, seed=1)
    assert mc.p_sufficient == pytest.approx(np.mean(mc.forces_N <= cap))
    assert 0.8 < mc.p_sufficient <= 1.0
    assert mc.p5_N < mc.p50_N < mc.p95_N
    assert sizing.force_monte_carlo(1.0, n=1000).p_sufficient == 0.0
    same = sizing.force_monte_carlo(cap, n=500, seed=3).forces_N
    assert np.array_equal(same, sizing.force_monte_carlo(cap, n=500, seed=3).forces_N)


def test_monte_carlo_against_its_model_integrated_numerically():
    """The documented model, integrated without sampling: P(F <= cap) = mean over the 18 cells c of
    the integral over the thickness t ~ N(127.82, 9.12) um of Phi((cap / (pi d t) - c) / s), s half
    the mean within-internode spread; mean and spread of F = pi d t PSS from the moments of a product
    of independent factors (the truncation at t > 0 and the clip at 0.1 MPa are 14 sd away)."""
    from scipy import integrate, stats

    cap = units.ozf_to_n(191)
    mc = sizing.force_monte_carlo(cap, n=100_000, seed=2)
    table = sizing.load_table_2_2().to_numpy(float)
    cells, s = table.ravel(), float(np.mean(table.std(axis=1, ddof=1))) / 2
    mt, st, k = sizing.LEAF_THICKNESS_M, sizing.LEAF_THICKNESS_SD_M, np.pi * sizing.SAMPLE_DIAMETER_M
    assert (mt, st) == (127.82e-6, 9.12e-6)  # Table 2.1, no shading

    def p_cell(c):
        return integrate.quad(lambda t: stats.norm.pdf(t, mt, st) * stats.norm.cdf((cap / (k * t) / 1e6 - c) / s),
                              mt - 8 * st, mt + 8 * st)[0]

    p = float(np.mean([p_cell(c) for c in cells]))
    se = np.sqrt(p * (1 - p) / mc.forces_N.size)
    assert abs(mc.p_sufficient - p) <= 4.5 * se, (mc.p_sufficient, p)
    mean = k * mt * cells.mean() * 1e6
    sd = k * 1e6 * np.sqrt((mt**2 + st**2) * (np.mean(cells**2) + s**2) - mt**2 * cells.mean() ** 2)
    assert mean == pytest.approx(42.998, abs=0.01)  # pi x 20 mm x 127.82 um x 5.354 MPa
    assert abs(mc.forces_N.mean() - mean) <= 4.5 * sd / np.sqrt(mc.forces_N.size)
    assert mc.forces_N.std() == pytest.approx(sd, rel=0.02)


def test_requirements_table_has_a_to_h():
    req = sizing.load_requirements()
    assert list(req.index) == list("abcdefgh")
    assert req.loc["f", "limit"] == "200" and req.loc["g", "unit"] == "kg"


@pytest.mark.parametrize(
    "bad, word",
    [
        (sizing.punch_force, "sample diameter"),
    ],
)
def test_bad_scalar_inputs(bad, word):
    with pytest.raises(InvalidParameter, match=word):
        bad(-0.02)


def test_cli_json(capsys):
    assert main(["size", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert 42.9 <= d["punch_force_N"] <= 43.0
    assert 154.3 <= d["punch_force_ozf"] <= 154.7
    assert 0.225 <= d["tray_torque_Nm"] <= 0.230
    assert d["steps_per_sample"] == 10
    assert d["solenoid"]["margin"] > 1 and d["stepper"]["margin"] > 1
    assert d["solenoid"]["name"] and d["stepper"]["name"]


def test_cli_options_change_the_result(capsys):
    assert main(["size", "--json", "--tray-radius-m", "0.05", "--holes", "10"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["tray_torque_Nm"] == pytest.approx(sizing.tray_torque(radius_m=0.05))
    assert d["steps_per_sample"] == 20


def test_cli_table_shows_both(capsys):
    assert main(["size"]) == 0
    out = capsys.readouterr().out
    assert "42.97 N" in out and "42.95 N" in out and "154.47 ozf" in out


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--leaf-thickness-um", "-5"], "--leaf-thickness-um"),
        (["--holes", "0"], "--holes"),
        (["--holes", "24"], "holes=24"),
        (["--pss-mpa", "nan"], "--pss-mpa"),
        (["--friction", "0"], "--friction"),
    ],
)
def test_cli_bad_input_is_one_line_exit_2(capsys, argv, needle):
    assert main(["size", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err


def test_console_script_exit_code_and_single_line():
    p = subprocess.run(
        [sys.executable, "-m", "leafkit", "size", "--leaf-thickness-um", "-5"], capture_output=True, text=True
    )
    assert p.returncode == 2
    assert p.stderr.strip().count("\n") == 0 and "leaf-thickness" in p.stderr
    p = subprocess.run([sys.executable, "-m", "leafkit", "size", "--no-such-option"], capture_output=True, text=True)
    assert p.returncode == 2 and "unrecognized arguments" in p.stderr and "Traceback" not in p.stderr


# --------------------------------------------------------------------------- thesis arithmetic, checked by hand


def test_eq_2_1_by_hand_and_the_thesis_rounding():
    # pi d t PSS = 3.14159265 x 0.020 m x 127.82e-6 m x 5.35e6 Pa = 13.67674 N x pi
    assert sizing.punch_force() == pytest.approx(42.96675, abs=1e-5)
    assert sizing.punch_force(pi=3.14) == pytest.approx(42.94496, abs=1e-5)  # prints 42.94 to 2 dp
    # the thesis's 154.47 ozf is the pi = 3.14 force; its 42.95 N would be 154.49 ozf
    assert round(units.n_to_ozf(sizing.punch_force(pi=3.14)), 2) == 154.47
    assert round(units.n_to_ozf(42.95), 2) == 154.49
    notes = " ".join(sizing.THESIS_NOTES)
    assert "3.14" in notes and "154.49" in notes and "0.228" in notes and "radius" in notes


def test_eq_2_2_by_hand():
    # 2/3 x 0.492 x 0.71 kg x 9.80665 m/s^2 x 0.1 m = 0.228377 N m; the thesis prints 0.22
    assert sizing.tray_torque() == pytest.approx(0.228377, abs=1e-6)
    assert round(sizing.tray_torque(), 2) != sizing.THESIS["tray_torque_Nm"]


def test_force_scales_with_the_cut_perimeter_and_torque_with_mass():
    f = sizing.punch_force()
    for d_mm in (10, 25, 40):
        assert sizing.punch_force(d_mm * 1e-3) == pytest.approx(f * d_mm / 20)
    # another leaf: the highest cell of Table 2.2 (December, internode 3)
    assert sizing.punch_force(pss_pa=7.13e6) == pytest.approx(f * 7.13 / 5.35)
    assert sizing.tray_torque(mass_kg=1.42) == pytest.approx(2 * sizing.tray_torque())


def test_table_csvs_match_the_thesis_cell_by_cell():
    t21 = sizing.load_table_2_1().set_index("shading")
    assert t21.loc["No"].drop("reliable").tolist() == [27.27, 2.15, 20.80, 2.22, 127.82, 9.12]
    assert t21.loc["With 30% luminousness"].drop("reliable").tolist() == [25.89, 2.15, 27.27, 2.15, 27.27, 2.15]
    assert t21.loc["With 10% luminousness"].drop("reliable").tolist() == [27.27, 2.15] * 3
    assert t21["reliable"].tolist() == [True, False, False]
    t22 = sizing.load_table_2_2()
    assert t22.loc[[6, 5, 4, 3, 2, 1]].to_numpy().tolist() == [
        [4.42, 3.59, 4.45], [4.89, 4.21, 4.98], [5.68, 5.02, 6.83],
        [5.48, 4.91, 7.13], [5.98, 5.33, 6.49], [5.65, 5.15, 6.18],
    ]
    assert sizing.LEAF_THICKNESS_M == 127.82e-6 and sizing.PSS_PA == 5.35e6


# --------------------------------------------------------------------------- indexing and bad values


def test_suggested_hole_counts_really_index():
    for step in (1.8, 0.9, 7.5, 15.0):
        with pytest.raises(InvalidParameter, match="hole counts that index exactly: ") as exc:
            sizing.stepper_indexing(7, step)
        counts = [int(h) for h in str(exc.value).rsplit(": ", 1)[1].split(", ")]
        for h in counts:
            assert sizing.stepper_indexing(h, step).steps_per_sample >= 1


def test_suggested_hole_counts_are_the_nearest_divisors_of_a_turn():
    """The three hole counts nearest to the asked one that divide the steps of a full turn, against a
    walk over every count; at a million microsteps too (the walk itself took seconds there)."""
    for holes, step, micro in [(7, 1.8, 1), (7, 1.8, 16), (13, 0.9, 8), (21, 7.5, 1), (7, 1.8, 10**6)]:
        full = round(360 / step * micro)
        with pytest.raises(InvalidParameter, match="hole counts that index exactly: ") as exc:
            sizing.stepper_indexing(holes, step, microsteps=micro)
        counts = [int(h) for h in str(exc.value).rsplit(": ", 1)[1].split(", ")]
        lo, hi = max(1, holes - 200), holes + 200  # the nearest divisors lie within this window here
        brute = sorted((h for h in range(lo, hi) if full % h == 0), key=lambda h: (abs(h - holes), h))[:3]
        assert counts == sorted(brute)
    with pytest.raises(InvalidParameter, match="must divide the 2000000000000 steps"):
        sizing.stepper_indexing(7, 1.8, microsteps=10**10)


def test_step_angle_that_does_not_divide_a_turn_suggests_nothing():
    for step in (0.7, 7.0):
        with pytest.raises(InvalidParameter, match="no hole count indexes exactly") as exc:
            sizing.stepper_indexing(20, step)
        assert "hole counts that index exactly" not in str(exc.value)


@pytest.mark.parametrize(
    "call, word",
    [
        (lambda: sizing.punch_force(0.015, 0.001, 1e-320), "punch force"),  # underflows to 0
        (lambda: sizing.tray_torque(1e-200, 1e-200, 0.1), "tray torque"),
        (lambda: sizing.punch_force(15), r"sample diameter must be a length in metres of at most 0\.5 m \(a length "
                                         r"in millimetres / 1000\?\), got 15 m"),  # 15 mm: 32 kN before
        (lambda: sizing.punch_force(0.015, 2), "leaf thickness must be a length in metres"),
        (lambda: sizing.tray_torque(radius_m=88), "tray radius must be a length in metres"),
        (lambda: sizing.punch_force([-0.015, float("nan")]), "sample diameter must be positive finite numbers"),
        (lambda: sizing.punch_force([0.01, 15]), "sample diameter must be lengths in metres"),
        (lambda: sizing.punch_force(pi=0), "pi"),
        (lambda: sizing.force_monte_carlo(100.0, n=100, diameter_m=-0.02), "sample diameter"),
        (lambda: sizing.force_monte_carlo(100.0, n=2.5), "n must"),
        (lambda: sizing.force_monte_carlo(100.0, n=10, seed=-1), "seed must be an integer >= 0"),
        (lambda: sizing.torque_grid([0.4, float("nan")], [0.7]), "finite"),
        (lambda: sizing.torque_grid([0.4], [0.7], radius_m=-0.1), "tray radius"),
        (lambda: sizing.size(sizing.SizingInputs(solenoid_min_margin=0.5)), "solenoid minimum margin"),
    ],
)
def test_bad_values_raise_leafkit_errors(call, word):
    with pytest.raises(InvalidParameter, match=word):
        call()


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--sample-diameter-mm", "1e308"], "sample diameter must be a length in metres of at most 0.5 m"),
        (["--tray-mass-kg", "1e308", "--tray-radius-m", "1e308"], "tray radius must be a length in metres"),
        (["--tray-mass-kg", "1e308"], "tray torque"),  # out of floating-point range
        (["--solenoid-margin", "0.5"], "--solenoid-margin"),
        (["--stepper-margin", "0"], "--stepper-margin"),
        (["--step-angle-deg", "0.7"], "no hole count"),
        (["--json", "--sample-diameter-mm", "1e308"], "sample diameter"),
    ],
)
def test_cli_more_bad_input(capsys, argv, needle):
    assert main(["size", *argv]) == 2
    cap = capsys.readouterr()
    assert len(cap.err.strip().splitlines()) == 1 and needle in cap.err and cap.out == ""


def test_cli_student_variants(capsys):
    assert main(["size", "--json", "--sample-diameter-mm", "10", "--holes", "25"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["punch_force_N"] == pytest.approx(sizing.punch_force() / 2)
    assert d["steps_per_sample"] == 8 and d["degrees_per_sample"] == pytest.approx(14.4)
    assert d["thesis_notes"] == list(sizing.THESIS_NOTES)
    # a heavier tray needs more than the catalogue's steppers give at x2: reported, exit 1
    assert main(["size", "--json", "--tray-mass-kg", "1.42"]) == 1
    d = json.loads(capsys.readouterr().out)
    assert d["stepper"]["name"] is None and d["tray_torque_Nm"] == pytest.approx(2 * sizing.tray_torque())


def test_cli_table_keeps_thesis_column_to_the_thesis(capsys):
    assert main(["size", "--sample-diameter-mm", "10", "--holes", "200"]) == 0
    out = capsys.readouterr().out
    force_row = next(line for line in out.splitlines() if line.startswith("punch force"))
    assert "21.48 N" in force_row and force_row.rstrip().endswith("42.95 N = 154.47 ozf")
    assert "= 1 step " in out
    assert "154.49 ozf" in out and "0.22" in out  # the thesis's inconsistencies are stated


def test_notebook_runs_with_non_thesis_parameters(tmp_path, monkeypatch):
    """The notebook with inputs for which no catalogue part fits (a bigger disc, a heavier tray)."""
    import papermill

    from leafkit import paths

    monkeypatch.setenv("LEAFKIT_REPORTS", str(tmp_path / "reports"))
    monkeypatch.setenv("LEAFKIT_GENERATED", str(tmp_path / "generated"))
    nb = paths.notebooks_dir() / "01_sizing.ipynb"
    papermill.execute_notebook(
        str(nb), str(tmp_path / "out.ipynb"), kernel_name="python3", progress_bar=False,
        parameters={"mode": "smoke", "sample_diameter_mm": 40.0, "tray_mass_kg": 1.42, "holes": 25},
    )
    assert (tmp_path / "reports" / "sizing" / "torque_sensitivity.png").exists()
    import nbformat

    text = "\n".join(
        "".join(o.get("text", "")) + "".join(o.get("data", {}).get("text/plain", "")) + "".join(o.get("data", {}).get("text/html", ""))
        for c in nbformat.read(tmp_path / "out.ipynb", as_version=4).cells if c.cell_type == "code" for o in c.get("outputs", [])
    )
    # a 40 mm disc needs ~309 ozf: no solenoid of the catalogue reaches x1.2, and the table says so
    assert "NOT FOUND" in text and "none in the catalogue" in text
    result = sizing.size(sizing.SizingInputs(sample_diameter_m=0.04, tray_mass_kg=1.42, holes=25))
    assert result.solenoid.component is None  # the library agrees that none fits


@pytest.mark.parametrize("bad", [True, "1.5", 0.99, float("nan")])
def test_margins_must_be_numbers_of_at_least_one(bad):
    """A margin that is not a number (a bool, a string) or is below 1 is refused in one line, never compared."""
    with pytest.raises(InvalidParameter, match="solenoid minimum margin .* must be a number >= 1"):
        sizing.size(sizing.SizingInputs(solenoid_min_margin=bad))


def test_monte_carlo_sample_count_must_be_a_whole_number():
    with pytest.raises(InvalidParameter, match="n must be an integer"):
        sizing.force_monte_carlo(191 * 0.278, n=2.5)
