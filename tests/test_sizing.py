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
