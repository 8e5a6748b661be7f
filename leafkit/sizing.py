"""Chapter 2 sizing: punch force (Eq. 2.1), tray torque (Eq. 2.2), stepper indexing, component choice.

Every function takes SI units (m, Pa, kg) and returns SI units; the thesis's
imperial figures (ounce-force) come from :mod:`leafkit.units`.

Thesis figures reproduced here, with what the thesis leaves open:

* Eq. 2.1, ``F = pi d t PSS``: d = 20 mm, t = 127.82 um, PSS = 5.35 MPa gives
  42.97 N with pi.  The thesis's figures come from pi = 3.14, which gives
  42.94496 N = 154.47 ozf; the thesis prints that force as 42.95 N (42.945
  rounded up; 42.95 N itself is 154.49 ozf).  :func:`punch_force` takes ``pi``
  so both can be shown.
* Eq. 2.2, ``M = 2/3 mu m g r``: mu = 0.492, m = 0.71 kg, r = 0.1 m gives
  0.228 N m, 0.23 to two decimals; the thesis prints 0.22 (truncated).  The
  thesis calls r "the diameter of the disk" but puts in the tray radius
  (0.1 m); the formula is the friction torque of a uniformly loaded disc of
  *radius* r, which is what we use.
* Indexing: 20 holes -> 18 deg per sample -> 10 full steps of 1.8 deg.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from leafkit import units
from leafkit.errors import FileFormatError, InvalidParameter, number, positive

# Thesis values (section 2.2), the defaults of every function below.
SAMPLE_DIAMETER_M = 0.020
LEAF_THICKNESS_M = 127.82e-6
LEAF_THICKNESS_SD_M = 9.12e-6
PSS_PA = 5.35e6
FRICTION_PLA = 0.492  # sliding friction of PLA on PLA (Pawlak 2018)
TRAY_MASS_KG = 0.71  # tray + trilobe shaft
TRAY_RADIUS_M = 0.1
HOLES = 20
STEP_ANGLE_DEG = 1.8

THESIS = {
    "punch_force_N": 42.95,
    "punch_force_ozf": 154.47,
    "tray_torque_Nm": 0.22,
    "steps_per_sample": 10,
    "solenoid_force_ozf": 191.0,
    "stepper_torque_Nm": 0.46,
}

# Where the thesis's printed figures and its own inputs disagree; shown beside the thesis's numbers.
THESIS_NOTES = (
    "Eq. 2.1: the thesis's 42.95 N and 154.47 ozf come from pi = 3.14 (42.945 N = 154.47 ozf); "
    "42.95 N itself is 154.49 ozf, and pi gives 42.97 N",
    "Eq. 2.2: the thesis's inputs give 0.228 N m (0.23 to two decimals); it prints 0.22",
    "Eq. 2.2: the thesis calls r the disc's diameter but puts in 0.1 m, the tray's radius; leafkit uses the radius",
)

# Selection margins (rating / requirement).  The thesis picks a 191 ozf solenoid for 154.5 ozf
# (x1.24) and a 0.46 N m stepper for 0.22 N m (x2, "to take the break-out torque into
# consideration"); these defaults reproduce both choices from the catalogue.
SOLENOID_MIN_MARGIN = 1.2
STEPPER_MIN_MARGIN = 2.0


def punch_force(
    diameter_m: float = SAMPLE_DIAMETER_M,
    thickness_m: float = LEAF_THICKNESS_M,
    pss_pa: float = PSS_PA,
    *,
    pi: float = math.pi,
) -> float:
    """Punch force in N to shear a disc of ``diameter_m`` from a leaf (Eq. 2.1, ``F = pi d t PSS``).

    Broadcasts over numpy arrays (for sensitivity studies); scalars are validated.
    """
    positive("pi", pi)
    d = _inputs("sample diameter", diameter_m, "m")
    t = _inputs("leaf thickness", thickness_m, "m")
    s = _inputs("PSS", pss_pa, "Pa")
    if np.ndim(d) == 0 and np.ndim(t) == 0 and np.ndim(s) == 0:
        return _finite_result("punch force", pi * d * t * s, "N")
    return pi * d * t * s


#: Largest lengths the sizing equations take, in metres: a punch, a leaf and a tray of a field robot
#: are far below them, so a larger value is a length in millimetres (15 for a 15 mm punch: 32 kN).
MAX_LENGTH_M = {"sample diameter": 0.5, "leaf thickness": 0.01, "tray radius": 2.0}


def _inputs(name: str, value, unit: str = ""):
    """``value`` (a number or an array) checked finite and > 0, and for a length below its bound;
    a float for a number, a float array otherwise."""
    high = MAX_LENGTH_M.get(name)
    hint = f" of at most {high:g} m (a length in millimetres / 1000?)" if high is not None else ""
    if np.ndim(value) == 0:
        v = positive(name, value, unit)
        if high is not None and v > high:
            raise InvalidParameter(f"{name} must be a length in metres{hint}, got {value!r} m")
        return v
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidParameter(f"{name} must be positive numbers{f' ({unit})' if unit else ''}, got {value!r:.60}") from None
    if not (np.isfinite(a).all() and (a > 0).all()):
        raise InvalidParameter(f"{name} must be positive finite numbers{f' ({unit})' if unit else ''}, got {value!r:.60}")
    if high is not None and (a > high).any():
        raise InvalidParameter(f"{name} must be lengths in metres{hint}, got up to {a.max():g} m")
    return a


def _finite_result(name: str, value: float, unit: str) -> float:
    """``value`` as a float, or InvalidParameter when valid inputs over- or underflow it."""
    v = float(value)
    if not math.isfinite(v) or v <= 0:
        raise InvalidParameter(f"{name} is {v!r} {unit} for these inputs (out of floating-point range); "
                               "give inputs of a physical size")
    return v


def tray_torque(
    friction: float = FRICTION_PLA,
    mass_kg: float = TRAY_MASS_KG,
    radius_m: float = TRAY_RADIUS_M,
    *,
    g: float = units.G,
) -> float:
    """Torque in N m to turn a disc of ``radius_m`` sliding on its base (Eq. 2.2, ``M = 2/3 mu m g r``).

    ``radius_m`` is the tray's radius (the thesis's text says diameter but uses 0.1 m, the radius).
    Broadcasts over numpy arrays.
    """
    positive("g", g, "m/s^2")
    mu = _inputs("friction coefficient", friction)
    m = _inputs("tray mass", mass_kg, "kg")
    r = _inputs("tray radius", radius_m, "m")
    if np.ndim(mu) == 0 and np.ndim(m) == 0 and np.ndim(r) == 0:
        return _finite_result("tray torque", 2.0 / 3.0 * mu * m * g * r, "N m")
    return 2.0 / 3.0 * mu * m * g * r


@dataclass(frozen=True)
class Indexing:
    """How the stepper advances the tray by one hole."""

    holes: int
    degrees_per_sample: float
    step_angle_deg: float
    microsteps: int
    steps_per_sample: int


def stepper_indexing(holes: int = HOLES, step_angle_deg: float = STEP_ANGLE_DEG, microsteps: int = 1) -> Indexing:
    """Steps per sample for a tray of ``holes`` equally spaced holes.

    Raises InvalidParameter when one hole is not a whole number of (micro)steps, naming the
    nearest hole counts that are.
    """
    if isinstance(holes, bool) or not isinstance(holes, (int, np.integer)) or holes < 1:
        raise InvalidParameter(f"holes must be a whole number >= 1, got {holes!r}")
    step = positive("step angle", step_angle_deg, "deg")
    if isinstance(microsteps, bool) or not isinstance(microsteps, (int, np.integer)) or microsteps < 1:
        raise InvalidParameter(f"microsteps must be a whole number >= 1, got {microsteps!r}")
    if step > 360.0:
        raise InvalidParameter(f"step angle must be at most 360 deg, got {step_angle_deg!r}")
    per_sample = 360.0 / holes
    steps = per_sample / (step / microsteps)
    if steps < 1 - 1e-9:  # a hole closer to the next than one (micro)step cannot be indexed at all
        raise InvalidParameter(f"holes={holes} leaves {per_sample:.3g} deg per sample, less than one step of "
                               f"{step / microsteps:g} deg; at most {int(360.0 / (step / microsteps) + 1e-9)} holes")
    if abs(steps - round(steps)) > 1e-9:
        per_turn = 360.0 / step * microsteps
        if abs(per_turn - round(per_turn)) > 1e-9:  # then 360/holes is never a whole number of steps
            raise InvalidParameter(
                f"holes={holes} needs {steps:.3f} steps of {step / microsteps:g} deg per sample, not a whole number; "
                f"a full turn is {per_turn:.3f} steps, so no hole count indexes exactly with this step angle"
            )
        full = round(per_turn)
        if full > 10**12:  # the divisors below would take a million-element array per 1e12
            raise InvalidParameter(
                f"holes={holes} needs {steps:.3f} steps of {step / microsteps:g} deg per sample, not a whole "
                f"number; a hole count must divide the {full} steps of a full turn"
            )
        # the divisors of the steps per turn, in pairs up to its square root (a walk to ``full`` took
        # seconds at a million microsteps)
        low = np.arange(1, math.isqrt(full) + 1, dtype=np.int64)
        low = low[full % low == 0]
        ok = np.union1d(low, full // low)
        near = sorted(ok.tolist(), key=lambda h: (abs(h - holes), h))[:3]
        raise InvalidParameter(
            f"holes={holes} needs {steps:.3f} steps of {step / microsteps:g} deg per sample, not a whole number; "
            f"hole counts that index exactly: {', '.join(map(str, sorted(near)))}"
        )
    return Indexing(int(holes), per_sample, step, int(microsteps), int(round(steps)))


# --------------------------------------------------------------------------- data tables


def load_table_2_1():
    """Table 2.1 (leaf thickness under shading) as a DataFrame; see data/table_2_1.csv for its caveat."""
    import pandas as pd

    from leafkit.paths import data_file

    return pd.read_csv(data_file("table_2_1.csv"), comment="#")


def load_table_2_2():
    """Table 2.2 (PSS by internode and month, MPa) as a DataFrame indexed by internode."""
    import pandas as pd

    from leafkit.paths import data_file

    return pd.read_csv(data_file("table_2_2.csv"), comment="#").set_index("internode")


def load_requirements():
    """Requirements a-h of section 2.1 as a DataFrame."""
    import pandas as pd

    from leafkit.paths import data_file

    return pd.read_csv(data_file("requirements.csv"), comment="#", dtype={"limit": str}).set_index("id")


#: The kinds of component the catalogue lists (load_catalogue reads each from its own section).
KINDS = ("solenoid", "stepper")


@dataclass(frozen=True)
class Component:
    kind: str  # one of KINDS
    name: str
    rating: float  # solenoid force in N, or stepper holding torque in N m
    source: str
    extra: dict = field(default_factory=dict)


def load_catalogue(path: str | Path | None = None) -> list[Component]:
    """The component catalogue (data/components.yaml) as a list of :class:`Component`."""
    import yaml

    from leafkit.paths import data_file

    path = Path(path) if path else data_file("components.yaml")
    try:
        raw = yaml.safe_load(path.read_text())
        out = [
            Component("solenoid", s["name"], units.ozf_to_n(float(s["force_ozf"])), s.get("source", ""), s)
            for s in raw.get("solenoids", [])
        ]
        out += [
            Component("stepper", s["name"], float(s["holding_torque_Nm"]), s.get("source", ""), s)
            for s in raw.get("steppers", [])
        ]
    except (KeyError, TypeError, ValueError, AttributeError, yaml.YAMLError) as exc:
        raise FileFormatError(f"{path}: bad component catalogue entry ({exc})") from None
    return out


@dataclass(frozen=True)
class Choice:
    """The chosen component and its margin (rating / requirement)."""

    component: Component | None
    required: float
    margin: float
    min_margin: float
    rejected: tuple[tuple[str, float], ...]  # (name, margin) of cheaper parts that fall short


def choose(kind: str, required: float, catalogue: list[Component], min_margin: float) -> Choice:
    """Smallest-rated component of ``kind`` whose rating / ``required`` >= ``min_margin``."""
    required = positive(f"the required {kind} rating", required)
    min_margin = positive("min_margin", min_margin)
    if kind not in KINDS:  # a misspelt kind would read as "nothing in the catalogue is enough"
        raise InvalidParameter(f"kind must be one of {', '.join(KINDS)}; got {kind!r}")
    parts = sorted((c for c in catalogue if c.kind == kind), key=lambda c: c.rating)
    rejected = []
    for c in parts:
        margin = c.rating / required
        if margin >= min_margin:
            return Choice(c, required, margin, min_margin, tuple(rejected))
        rejected.append((c.name, margin))
    return Choice(None, required, float("nan"), min_margin, tuple(rejected))


# --------------------------------------------------------------------------- the whole sizing


@dataclass(frozen=True)
class SizingInputs:
    sample_diameter_m: float = SAMPLE_DIAMETER_M
    leaf_thickness_m: float = LEAF_THICKNESS_M
    pss_pa: float = PSS_PA
    friction: float = FRICTION_PLA
    tray_mass_kg: float = TRAY_MASS_KG
    tray_radius_m: float = TRAY_RADIUS_M
    holes: int = HOLES
    step_angle_deg: float = STEP_ANGLE_DEG
    solenoid_min_margin: float = SOLENOID_MIN_MARGIN
    stepper_min_margin: float = STEPPER_MIN_MARGIN


@dataclass(frozen=True)
class SizingResult:
    inputs: SizingInputs
    punch_force_N: float
    punch_force_N_pi_3_14: float
    tray_torque_Nm: float
    indexing: Indexing
    solenoid: Choice
    stepper: Choice

    @property
    def punch_force_ozf(self) -> float:
        return units.n_to_ozf(self.punch_force_N)

    def to_dict(self) -> dict[str, Any]:
        """The JSON of ``leafkit size --json``."""

        def comp(choice: Choice, unit_key: str, value) -> dict[str, Any]:
            c = choice.component
            return {
                "name": c.name if c else None,
                unit_key: value(c) if c else None,
                "margin": choice.margin if c else None,
                "min_margin": choice.min_margin,
                "source": c.source if c else None,
                "rejected": [{"name": n, "margin": m} for n, m in choice.rejected],
            }

        return {
            "inputs": asdict(self.inputs),
            "punch_force_N": self.punch_force_N,
            "punch_force_ozf": self.punch_force_ozf,
            "punch_force_N_thesis_pi": self.punch_force_N_pi_3_14,
            "punch_force_ozf_thesis_pi": units.n_to_ozf(self.punch_force_N_pi_3_14),
            "tray_torque_Nm": self.tray_torque_Nm,
            "degrees_per_sample": self.indexing.degrees_per_sample,
            "steps_per_sample": self.indexing.steps_per_sample,
            "solenoid": comp(self.solenoid, "force_ozf", lambda c: units.n_to_ozf(c.rating)),
            "stepper": comp(self.stepper, "torque_Nm", lambda c: c.rating),
            "thesis": dict(THESIS),
            "thesis_notes": list(THESIS_NOTES),
        }


def min_margin(name: str, value: float) -> float:
    """A selection margin: a finite number >= 1 (a part rated below the requirement cannot do the job)."""
    return float(number(f"{name} (a part rated below the requirement cannot do the job)", value, 1.0))


def size(inputs: SizingInputs | None = None, catalogue: list[Component] | None = None) -> SizingResult:
    """Run the whole chapter 2 sizing: force, torque, indexing and component choice."""
    p = inputs or SizingInputs()
    force = punch_force(p.sample_diameter_m, p.leaf_thickness_m, p.pss_pa)
    force_314 = punch_force(p.sample_diameter_m, p.leaf_thickness_m, p.pss_pa, pi=3.14)
    torque = tray_torque(p.friction, p.tray_mass_kg, p.tray_radius_m)
    idx = stepper_indexing(p.holes, p.step_angle_deg)
    solenoid_margin = min_margin("solenoid minimum margin", p.solenoid_min_margin)
    stepper_margin = min_margin("stepper minimum margin", p.stepper_min_margin)
    cat = catalogue if catalogue is not None else load_catalogue()
    return SizingResult(
        p,
        force,
        force_314,
        torque,
        idx,
        choose("solenoid", force, cat, solenoid_margin),
        choose("stepper", torque, cat, stepper_margin),
    )


# --------------------------------------------------------------------------- sensitivity


def force_sensitivity(diameter_m: float = SAMPLE_DIAMETER_M):
    """Punch force for every PSS cell of Table 2.2 and thickness at mean and mean +- sd of Table 2.1.

    Returns a DataFrame with columns internode, month, pss_mpa, thickness_um, force_N.
    """
    import pandas as pd

    t22 = load_table_2_2()
    rows = []
    for k in (-1, 0, 1):
        t = LEAF_THICKNESS_M + k * LEAF_THICKNESS_SD_M
        for internode, row in t22.iterrows():
            for month, pss in row.items():
                rows.append(
                    {
                        "internode": int(internode),
                        "month": month.replace("_mpa", ""),
                        "pss_mpa": float(pss),
                        "thickness_um": t * 1e6,
                        "thickness_case": {-1: "mean - sd", 0: "mean", 1: "mean + sd"}[k],
                        "force_N": punch_force(diameter_m, t, float(pss) * 1e6),
                    }
                )
    return pd.DataFrame(rows)


@dataclass(frozen=True)
class MonteCarlo:
    forces_N: np.ndarray
    capacity_N: float
    p_sufficient: float
    p5_N: float
    p50_N: float
    p95_N: float


def force_monte_carlo(
    capacity_N: float,
    n: int = 100_000,
    seed: int = 0,
    diameter_m: float = SAMPLE_DIAMETER_M,
) -> MonteCarlo:
    """Probability that a solenoid of ``capacity_N`` punches a random leaf.

    Thickness ~ Normal(127.82 um, 9.12 um) (Table 2.1, no shading), truncated at > 0;
    PSS drawn uniformly from the 18 cells of Table 2.2 plus Normal noise with half the spread
    of the cells within their internode (the mean of the internodes' standard deviations): the
    drawn cell already carries the spread between cells, so the noise only smooths the 18 values
    into a density instead of adding that spread a second time (a crude but data-driven model of
    an unseen leaf).
    """
    positive("capacity", capacity_N, "N")
    positive("sample diameter", diameter_m, "m")
    n = int(number("n", n, 1, integer=True))
    rng = np.random.default_rng(number("seed", seed, 0, integer=True, none=True))
    t = rng.normal(LEAF_THICKNESS_M, LEAF_THICKNESS_SD_M, n)
    t = np.where(t > 0, t, LEAF_THICKNESS_M)
    cells = load_table_2_2().to_numpy(dtype=float)
    within_sd = float(np.mean(cells.std(axis=1, ddof=1)))
    pss = rng.choice(cells.ravel(), n) + rng.normal(0.0, within_sd / 2.0, n)
    pss = np.clip(pss, 0.1, None) * 1e6
    f = punch_force(diameter_m, t, pss)
    return MonteCarlo(
        f,
        float(capacity_N),
        float(np.mean(f <= capacity_N)),
        *(float(x) for x in np.percentile(f, [5, 50, 95])),
    )


def torque_grid(frictions, masses_kg, radius_m: float = TRAY_RADIUS_M) -> np.ndarray:
    """Tray torque (N m) on the grid friction x mass: shape (len(frictions), len(masses))."""
    try:  # a single number is a grid of one (np.atleast_1d); text is refused below
        f = np.atleast_1d(np.asarray(frictions, dtype=float)).reshape(-1)[:, None]
        m = np.atleast_1d(np.asarray(masses_kg, dtype=float)).reshape(-1)[None, :]
    except (TypeError, ValueError):
        raise InvalidParameter("frictions and masses must be numbers (a list of each)") from None
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(m))) or np.any(f <= 0) or np.any(m <= 0):
        raise InvalidParameter("frictions and masses must all be finite numbers > 0")
    positive("tray radius", radius_m, "m")
    return tray_torque(f, m, radius_m)
