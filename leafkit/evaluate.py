"""Field evaluation (thesis chapter 5): error metrics, matching estimates to truth, Table 5.1.

The thesis measured 46 rolling angles of 24 leaves with a protractor and
compared them with the angles its pipeline computed (Table 5.1, Fig. 5.2),
reporting one number: RMSE 6.53°.  This module recomputes that number from the
table (:func:`table_5_1_summary`) and adds what a reader needs to judge it:
mean absolute error, bias, a bootstrap 95 % interval and the Bland–Altman
limits of agreement.

For synthetic scenes, where every leaf's true rolling angles are known, it
matches the pipeline's :class:`~leafkit.fusion.LeafEstimate` s to the truth
leaves (box IoU, optimal assignment) and each leaf's estimated angles to its
truth segments (optimal assignment on the angle difference).  The field test
scores what a person with a protractor would measure -- target leaves within
0.8 m and at least 80 % visible, their parts (segments within 6° merged) of at
least 400 colour pixels seen at most 75° from face-on (:func:`leaf_exclusion`,
:func:`merge_parts`; the population of :mod:`leafkit.fusion.synthetic`) --
with the same rule for truth and detector boxes.  Nothing is dropped silently:
leaves outside the rule, boxes on them, unmatched detections, missed leaves,
estimates that failed and truth segments without an estimate are all counted.

Sign convention: an error is ``computed - measured`` (the pipeline's error),
in degrees.
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from leafkit.errors import FileFormatError, InvalidParameter, is_real, number

TABLE_5_1_FILE = "table_5_1.csv"
#: The RMSE row printed under Table 5.1 (section 5.2).
THESIS_RMSE_TABLE_DEG = 6.53
#: The RMSE quoted in the conclusion (chapter 6); the table's rows do not give it.
THESIS_RMSE_CONCLUSION_DEG = 6.5535
DEFAULT_SEED = 0
DEFAULT_N_RESAMPLES = 9999
# Which truth leaves and segments the synthetic field evaluation scores (docs/evaluation.md, "What is
# counted"): what a person with a protractor would measure, the population of
# leafkit.fusion.synthetic.select_leaves / segment_errors.  Everything else is counted, not scored.
#: Target leaves farther than this (m, median depth of their visible parts) are not scored: beyond the
#: row beside the robot (rows 0.76 m apart), and near fusion's max_depth (1 m), past which a box holds
#: only whatever is in front of the leaf.
DEFAULT_MAX_DISTANCE_M = 0.8
#: Target leaves less visible than this (share not hidden by other leaves) are not scored.
DEFAULT_MIN_VISIBLE_FRACTION = 0.8
#: Truth segments of a scored leaf seen by fewer colour pixels than this are not scored (see match_frame).
DEFAULT_MIN_SEGMENT_PIXELS = 400
#: Estimated angles with a mixture weight below this are not matched; 0 keeps every mixture mean, as
#: leafkit.fusion.synthetic.segment_errors does (a 400-pixel part of a 8000-pixel leaf weighs 0.05).
DEFAULT_MIN_WEIGHT = 0.0
#: Parts of a leaf whose truth angles chain within this (deg) are one part: fusion's G-means does not
#: split closer modes (FusionParams.min_separation_deg), and a protractor would read them as one.
DEFAULT_MERGE_WITHIN_DEG = 6.0
#: Parts seen more edge-on than this (deg between normal and line of sight) are not scored: the
#: renderer's own limit for a target leaf's main part.
DEFAULT_MAX_VIEW_DEG = 75.0


# --------------------------------------------------------------------------- metrics


def _pair(measured: Any, computed: Any) -> tuple[np.ndarray, np.ndarray]:
    """Two (N,) arrays of rolling angles in degrees (0..180), checked."""
    try:
        m = np.asarray(measured, dtype=float)
        c = np.asarray(computed, dtype=float)
    except (TypeError, ValueError):
        raise InvalidParameter("measured/computed angles: expected numbers (degrees)") from None
    if m.ndim > 1 or c.ndim > 1:  # flattening two 2-D arrays could pair the wrong angles
        raise InvalidParameter(f"measured and computed angles must be 1-D, got shapes {m.shape} and {c.shape}")
    m, c = m.ravel(), c.ravel()
    if m.shape != c.shape:
        raise InvalidParameter(
            f"measured and computed angles must have the same length, got {m.size} measured and {c.size} computed"
        )
    if m.size == 0:
        raise InvalidParameter("measured/computed angles: expected at least one pair, got none")
    if not (np.isfinite(m).all() and np.isfinite(c).all()):
        raise InvalidParameter("measured/computed angles: expected finite values, got NaN or infinity")
    for name, a in (("measured", m), ("computed", c)):
        _check_rolling(name, a)
    return m, c


#: At least this many angles, all within [0, pi], read as radians passed for degrees (a warning).
_RADIANS_HINT_N = 5


def _check_rolling(name: str, a: np.ndarray) -> None:
    """Rolling angles in degrees lie in 0..180: refuse others; warn when they look like radians."""
    if a.size == 0:
        return
    if a.min() < 0.0 or a.max() > 180.0:  # rolling angles lie in 0..180 (radians? another convention?)
        raise InvalidParameter(f"{name} angles must be rolling angles in degrees, 0..180, "
                               f"got values from {a.min():g} to {a.max():g}")
    # Radians cannot be told from degrees for certain, but five or more leaves all within 3.14 deg of
    # flat is rare in a field, and every angle in 0..pi is what radians look like.
    if a.size >= _RADIANS_HINT_N and a.max() <= math.pi and a.max() > 0:
        warnings.warn(f"all {a.size} {name} angles lie within 0..{math.pi:.4f}: radians? "
                      "leafkit's rolling angles are in degrees (0..180)", UserWarning, stacklevel=3)


def _check_seed(seed: Any) -> int | np.random.Generator:
    """A seed numpy accepts: a Generator, or an integer >= 0 (negative seeds raise ValueError in numpy).

    Returns it as numpy takes it: ``2.0`` (an integer) as ``2``, since ``np.random.default_rng(2.0)`` is a
    TypeError.
    """
    if isinstance(seed, np.random.Generator):
        return seed
    return number("seed", seed, 0, integer=True)


def rmse(measured: Any, computed: Any) -> float:
    """Root-mean-square error of ``computed`` against ``measured`` (both (N,), degrees)."""
    m, c = _pair(measured, computed)
    return float(np.sqrt(np.mean((c - m) ** 2)))


def mae(measured: Any, computed: Any) -> float:
    """Mean absolute error (degrees)."""
    m, c = _pair(measured, computed)
    return float(np.mean(np.abs(c - m)))


def bias(measured: Any, computed: Any) -> float:
    """Mean signed error ``mean(computed - measured)`` (degrees); > 0 means the pipeline reads high."""
    m, c = _pair(measured, computed)
    return float(np.mean(c - m))


def _rmse_stat(m, c, axis=-1):
    return np.sqrt(np.mean((c - m) ** 2, axis=axis))


def _mae_stat(m, c, axis=-1):
    return np.mean(np.abs(c - m), axis=axis)


def _bias_stat(m, c, axis=-1):
    return np.mean(c - m, axis=axis)


_STATS = {"rmse_deg": _rmse_stat, "mae_deg": _mae_stat, "bias_deg": _bias_stat}


def bootstrap_ci(
    measured: Any,
    computed: Any,
    statistic: str = "rmse_deg",
    *,
    level: float = 0.95,
    n_resamples: int = DEFAULT_N_RESAMPLES,
    seed: int | np.random.Generator = DEFAULT_SEED,
    groups: Any = None,
    return_method: bool = False,
) -> tuple[float, float] | tuple[float, float, str]:
    """Bootstrap confidence interval of an error statistic.

    Parameters
    ----------
    measured, computed : (N,) array_like, degrees
    statistic : {"rmse_deg", "mae_deg", "bias_deg"}
    level : confidence level, default 0.95
    n_resamples : number of bootstrap resamples
    seed : int or numpy Generator; the same seed gives the same interval
    groups : (N,) array_like, optional
        Cluster labels (the leaf of each angle).  Without them the pairs are
        resampled (``scipy.stats.bootstrap``, paired, BCa).  With them whole
        groups are resampled (percentile interval), because angles of the same
        leaf are not independent.

    return_method : also return the interval's method, "BCa", "percentile" (where BCa is
        undefined: a statistic that does not vary between resamples) or "cluster percentile".

    Returns
    -------
    (low, high) in degrees (and the method with ``return_method``).
    """
    from scipy import stats

    m, c = _pair(measured, computed)
    if not isinstance(statistic, str) or statistic not in _STATS:
        raise InvalidParameter(f"statistic must be one of {sorted(_STATS)}, got {statistic!r}")
    if isinstance(level, bool | str | bytes) or not isinstance(level, int | float | np.number) or not 0 < level < 1:
        raise InvalidParameter(f"level must be a number in (0, 1), got {level!r}")
    number("n_resamples", n_resamples, 100, integer=True)
    seed = _check_seed(seed)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    fn = _STATS[statistic]
    if groups is None:
        if m.size < 2:
            raise InvalidParameter(f"bootstrap needs at least 2 pairs, got {m.size}")
        with warnings.catch_warnings():  # BCa degenerates on constant errors: the percentile interval below
            warnings.simplefilter("ignore", RuntimeWarning)
            warnings.simplefilter("ignore", getattr(stats, "DegenerateDataWarning", RuntimeWarning))
            res = stats.bootstrap(
                (m, c), fn, paired=True, vectorized=True, n_resamples=int(n_resamples),
                confidence_level=level, method="BCa", rng=rng,
            )  # fmt: skip
        lo, hi = res.confidence_interval
        method = "BCa"
        if not (np.isfinite(lo) and np.isfinite(hi)):  # BCa degenerates on constant data
            res = stats.bootstrap(
                (m, c), fn, paired=True, vectorized=True, n_resamples=int(n_resamples),
                confidence_level=level, method="percentile", rng=rng,
            )  # fmt: skip
            lo, hi = res.confidence_interval
            method = "percentile"
        return (float(lo), float(hi), method) if return_method else (float(lo), float(hi))
    # scipy.stats.bootstrap resamples observations only; a cluster bootstrap (resample
    # whole leaves, keep their angles together) is written here for that reason.
    g = np.asarray(groups).ravel()
    if g.size != m.size:
        raise InvalidParameter(f"groups must have one label per pair ({m.size}), got {g.size}")
    try:
        labels, inverse = np.unique(g, return_inverse=True)
    except TypeError:  # labels that do not sort together (None beside numbers)
        raise InvalidParameter("groups must be labels of one kind (all numbers or all texts), "
                               f"got {sorted({type(v).__name__ for v in g})}") from None
    k = labels.size
    if k < 2:
        raise InvalidParameter(f"a group bootstrap needs at least 2 groups, got {k}")
    members = [np.flatnonzero(inverse == i) for i in range(k)]
    vals = np.empty(int(n_resamples))
    for r in range(int(n_resamples)):
        idx = np.concatenate([members[i] for i in rng.integers(0, k, size=k)])
        vals[r] = fn(m[idx], c[idx])
    alpha = (1 - level) / 2
    lo, hi = np.quantile(vals, [alpha, 1 - alpha])
    return (float(lo), float(hi), "cluster percentile") if return_method else (float(lo), float(hi))


@dataclass(frozen=True)
class BlandAltman:
    """Bland–Altman agreement between measured and computed angles (degrees).

    ``mean`` and ``diff`` are per pair: (measured + computed) / 2 and
    computed - measured.  Limits of agreement: bias ± 1.96 sd (sd with ddof=1).
    """

    mean: np.ndarray
    diff: np.ndarray
    bias_deg: float
    sd_deg: float
    loa_low_deg: float
    loa_high_deg: float
    n_outside: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "bias_deg": self.bias_deg,
            "sd_deg": self.sd_deg,
            "loa_low_deg": self.loa_low_deg,
            "loa_high_deg": self.loa_high_deg,
            "n_outside_loa": self.n_outside,
        }


def bland_altman(measured: Any, computed: Any, z: float = 1.96) -> BlandAltman:
    """Bland–Altman statistics (the formula is two lines; no maintained package in our stack has it)."""
    m, c = _pair(measured, computed)
    if m.size < 2:
        raise InvalidParameter(f"Bland–Altman needs at least 2 pairs, got {m.size}")
    z = number("z (standard deviations to each limit of agreement)", z, 0.0, low_open=True)  # -1.96 swapped them
    d = c - m
    b = float(d.mean())
    sd = float(d.std(ddof=1))
    lo, hi = b - z * sd, b + z * sd
    return BlandAltman(
        mean=(m + c) / 2, diff=d, bias_deg=b, sd_deg=sd, loa_low_deg=lo, loa_high_deg=hi,
        n_outside=int(np.count_nonzero((d < lo) | (d > hi))),
    )  # fmt: skip


@dataclass(frozen=True)
class AngleMetrics:
    """Error summary of N angle pairs (degrees); ``ci95`` holds bootstrap intervals per statistic."""

    n: int
    rmse_deg: float
    mae_deg: float
    bias_deg: float
    max_abs_error_deg: float
    ci95: dict[str, tuple[float, float]]
    ci95_method: str
    bland_altman: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["ci95"] = {k: [float(v[0]), float(v[1])] for k, v in self.ci95.items()}
        return d


def angle_metrics(
    measured: Any,
    computed: Any,
    *,
    seed: int = DEFAULT_SEED,
    n_resamples: int = DEFAULT_N_RESAMPLES,
    groups: Any = None,
) -> AngleMetrics:
    """RMSE, MAE, bias, max |error|, bootstrap 95 % intervals and Bland–Altman of (N,) angle pairs."""
    m, c = _pair(measured, computed)
    seed = _check_seed(seed)
    ci: dict[str, tuple[float, float]] = {}
    used: dict[str, str] = {}
    for name in _STATS if m.size >= 2 else ():
        *ci[name], used[name] = bootstrap_ci(m, c, name, n_resamples=n_resamples, seed=seed, groups=groups,
                                            return_method=True)
        ci[name] = tuple(ci[name])
    if m.size < 2:
        method = "not computed: a bootstrap needs at least 2 pairs"
    else:
        if groups is not None:
            kind = "leaf-cluster percentile"
        else:
            fell_back = [k for k, v in used.items() if v == "percentile"]
            kind = "paired BCa" if not fell_back else (
                "paired percentile (BCa undefined: the statistics do not vary between resamples)"
                if len(fell_back) == len(used) else
                f"paired BCa ({', '.join(fell_back)}: percentile, where BCa is undefined)")
        method = f"{kind} bootstrap, {n_resamples} resamples, seed {seed}"
    return AngleMetrics(
        n=int(m.size),
        rmse_deg=rmse(m, c),
        mae_deg=mae(m, c),
        bias_deg=bias(m, c),
        max_abs_error_deg=float(np.max(np.abs(c - m))),
        ci95=ci,
        ci95_method=method,
        bland_altman=bland_altman(m, c).to_dict() if m.size >= 2 else {},
    )


# --------------------------------------------------------------------------- Table 5.1


TABLE_COLUMNS = ("leaf", "measured_deg", "computed_deg")
#: A decimal number as a table cell holds it: ``12``, ``12.5``, ``.5``, ``1.2e1`` (no ``1_000``, no ``0x1``).
_DECIMAL = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")
#: A number with a decimal comma (``12,5``), read as such only in a ``;``- or tab-separated table.
_DECIMAL_COMMA = re.compile(r"[+-]?\d+,\d+")
#: A unit after a column name, ``measured_deg (°)``, ``computed_deg [deg]``: dropped from the name.
_UNIT = re.compile(r"\s*[(\[]\s*(?:°|deg|degrees?)\s*[)\]]$", re.IGNORECASE)
_NOT_FINITE = {"nan", "+nan", "-nan", "inf", "+inf", "-inf", "infinity", "+infinity", "-infinity"}


def _split_header(line: str) -> tuple[str, list[str]]:
    """The delimiter (``,``, ``;`` or tab) whose fields hold the table's columns, and those fields."""
    import csv

    tried = []
    for delim in (",", ";", "\t"):
        names = [_UNIT.sub("", n.strip()) for n in next(csv.reader([line], delimiter=delim))]
        found = len(set(TABLE_COLUMNS) & {n.lower() for n in names})
        if found == len(TABLE_COLUMNS):
            return delim, names
        tried.append((found, len(names), delim, names))
    _, _, delim, names = max(tried, key=lambda t: t[:2])  # the most columns found, then the most fields
    return delim, names


def load_table_5_1(path: str | Path | None = None):
    """Table 5.1 as a DataFrame with columns leaf (int), measured_deg, computed_deg (46 rows).

    Reads ``data/table_5_1.csv`` (its first line notes the source) unless ``path`` is given.
    A table of one's own is read the same way: UTF-8 text (a byte-order mark is allowed),
    any line ending, lines starting with ``#``, blank lines and lines of separators only
    skipped; a header naming ``leaf``, ``measured_deg`` and ``computed_deg`` (any order and
    letter case, a unit such as ``(°)`` after the name, other columns ignored), separated by
    ``,`` or, as a spreadsheet in a decimal-comma locale writes it, ``;`` or a tab (then
    ``12,5`` is 12.5).  No data row may have more fields than the header (a decimal comma in
    a ``,``-separated file); every cell of the three columns must be a finite number (a
    trailing ``°`` is allowed), the leaf an integer id, the angles rolling angles in
    0..180°.  Anything else is a FileFormatError naming the file, the row (and its line
    in the file) and the column: nothing is dropped, rounded or guessed.
    """
    import csv

    import pandas as pd

    from leafkit import paths
    from leafkit.errors import DataNotFound

    path = Path(path) if path is not None else paths.data_file(TABLE_5_1_FILE)
    name = f"Table 5.1 file {path}"
    if not path.exists():
        raise DataNotFound(f"{name} does not exist")
    if not path.is_file():
        raise FileFormatError(f"{name}: expected a CSV file, found a folder")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise FileFormatError(f"{name}: could not read it ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise FileFormatError(
            f"{name}: expected UTF-8 text (a spreadsheet's 'CSV UTF-8'), found byte 0x{raw[exc.start]:02x} "
            f"at byte {exc.start} that is not UTF-8"
        ) from None
    need = list(TABLE_COLUMNS)
    # (line number, text) of every line that is not blank or a '#' comment
    lines = [(i, ln) for i, ln in enumerate(re.split(r"\r\n|\r|\n", text), start=1)]
    lines = [(i, ln) for i, ln in lines if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise FileFormatError(f"{name}: expected a header line {','.join(need)} and rows, found no lines")
    header_line, header = lines[0]
    delim, names = _split_header(header)
    lower = [n.lower() for n in names]
    missing = [c for c in need if c not in lower]
    if missing:
        raise FileFormatError(
            f"{name}: expected columns {need} (any order, other columns ignored), found {names} "
            f"on line {header_line}; missing {missing}"
        )
    twice = [c for c in need if lower.count(c) > 1]
    if twice:
        raise FileFormatError(f"{name}: column {twice[0]!r} appears {lower.count(twice[0])} times in the header")
    col = {c: lower.index(c) for c in need}
    sep = {",": "','", ";": "';'", "\t": "a tab"}[delim]
    values: dict[str, list[float]] = {c: [] for c in need}
    parsed = [(line_no, next(csv.reader([line], delimiter=delim))) for line_no, line in lines[1:]]
    # a line of separators only (",,,", a spreadsheet's emptied row) holds no cell: not a row
    parsed = [(line_no, fields) for line_no, fields in parsed if any(f.strip() for f in fields)]
    if not parsed:
        raise FileFormatError(f"{name}: expected rows of {need}, found none")
    for row, (line_no, fields) in enumerate(parsed, start=1):
        at = f"{name}: row {row} (line {line_no})"
        if len(fields) > len(names):
            hint = " (if it holds a decimal comma: write 12.5, or separate the columns by ';')" if delim == "," else ""
            raise FileFormatError(
                f"{at}: expected {len(names)} fields separated by {sep} as in the header, found {len(fields)}{hint}"
            )
        for c in need:
            where = f"{at}, column {c!r}"
            if col[c] >= len(fields):
                raise FileFormatError(
                    f"{where}: expected {len(names)} fields separated by {sep} as in the header, "
                    f"found {len(fields)}: the cell is missing"
                )
            cell = fields[col[c]].strip()
            if not cell:
                raise FileFormatError(f"{where}: expected no empty cells, found an empty one")
            num = cell[:-1].rstrip() if cell.endswith("°") else cell
            if delim != "," and _DECIMAL_COMMA.fullmatch(num):
                num = num.replace(",", ".")
            if num.lower() in _NOT_FINITE:
                what = "not a number" if "nan" in num.lower() else "not finite"
                raise FileFormatError(f"{where}: expected a finite number, found {cell!r} ({what})")
            if not _DECIMAL.fullmatch(num):
                raise FileFormatError(f"{where}: expected a number, found {cell!r}")
            v = float(num)
            if not math.isfinite(v):
                raise FileFormatError(f"{where}: expected a finite number, found {cell!r} (not finite)")
            if c == "leaf" and v != int(v):
                raise FileFormatError(f"{where}: expected an integer leaf id, found {cell!r}")
            if c != "leaf" and not 0.0 <= v <= 180.0:
                raise FileFormatError(f"{where}: expected a rolling angle in degrees, 0..180, found {cell!r}")
            values[c].append(v)
    return pd.DataFrame(
        {"leaf": np.array(values["leaf"], dtype=np.int64), "measured_deg": np.array(values["measured_deg"]),
         "computed_deg": np.array(values["computed_deg"])}
    )  # fmt: skip


def table_5_1_summary(
    path: str | Path | None = None, *, seed: int = DEFAULT_SEED, n_resamples: int = DEFAULT_N_RESAMPLES
) -> dict[str, Any]:
    """Everything ``leafkit evaluate table-5-1`` reports, as a JSON-ready dict.

    ``rmse_deg`` is computed from the rows; ``thesis`` holds the two values the
    thesis prints and ``discrepancies`` says where they disagree with the rows.
    ``seed`` must be an integer >= 0 and ``n_resamples`` at least 100 (InvalidParameter).
    """
    seed = _check_seed(seed)
    number("n_resamples", n_resamples, 100, integer=True)
    df = load_table_5_1(path)
    m, c = df["measured_deg"].to_numpy(), df["computed_deg"].to_numpy()
    met = angle_metrics(m, c, seed=seed, n_resamples=n_resamples)
    n_leaves = int(df["leaf"].nunique())
    if n_leaves >= 2:
        by_leaf = {
            name: bootstrap_ci(m, c, name, n_resamples=n_resamples, seed=seed, groups=df["leaf"].to_numpy())
            for name in _STATS
        }
        by_leaf_method = f"leaf-cluster percentile bootstrap, {n_resamples} resamples, seed {seed}"
    else:  # resampling one leaf gives that leaf back: no interval to report
        by_leaf = {}
        by_leaf_method = "not computed: a leaf-cluster bootstrap needs at least 2 leaves, the table has 1"
    from leafkit import paths

    own = path is not None and Path(path).resolve() != (paths.data_dir() / TABLE_5_1_FILE).resolve()
    out: dict[str, Any] = {
        "source": str(path) if own else "Table 5.1 of the thesis (section 5.2), data/table_5_1.csv",
        "synthetic": False,
        "n": met.n,
        "n_leaves": n_leaves,
        "rmse_deg": round(met.rmse_deg, 4),
        "mae_deg": round(met.mae_deg, 4),
        "bias_deg": round(met.bias_deg, 4),
        "max_abs_error_deg": round(met.max_abs_error_deg, 4),
        "ci95": {k: [round(v[0], 4), round(v[1], 4)] for k, v in met.ci95.items()},
        "ci95_method": met.ci95_method,
        "ci95_by_leaf": {k: [round(v[0], 4), round(v[1], 4)] for k, v in by_leaf.items()},
        "ci95_by_leaf_method": by_leaf_method,
        "bland_altman": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in met.bland_altman.items()},
        "thesis": {"rmse_table_deg": THESIS_RMSE_TABLE_DEG, "rmse_conclusion_deg": THESIS_RMSE_CONCLUSION_DEG},
    }
    disc: list[str] = []
    if own:  # a user's own table: the thesis's printed figures say nothing about it
        del out["thesis"]
        out["discrepancies"] = disc
        return out
    if round(met.rmse_deg, 2) != THESIS_RMSE_TABLE_DEG:
        disc.append(f"Table 5.1 prints RMSE {THESIS_RMSE_TABLE_DEG} but its rows give {met.rmse_deg:.4f}")
    if abs(met.rmse_deg - THESIS_RMSE_CONCLUSION_DEG) > 5e-5:
        disc.append(
            f"the conclusion (chapter 6) quotes RMSE {THESIS_RMSE_CONCLUSION_DEG}; the 46 rows of Table 5.1 "
            f"give {met.rmse_deg:.4f} (difference {THESIS_RMSE_CONCLUSION_DEG - met.rmse_deg:+.4f} deg)"
        )
    out["discrepancies"] = disc
    return out


# --------------------------------------------------------------------------- matching


def box_iou(a: Any, b: Any) -> np.ndarray:
    """Pairwise IoU of boxes ``a`` (N, 4) and ``b`` (M, 4), xyxy pixels -> (N, M).

    Written here (a few numpy lines) because torchvision.ops.box_iou is not a dependency.
    """
    a = _boxes(a, "boxes a")
    b = _boxes(b, "boxes b")
    if a.shape[0] == 0 or b.shape[0] == 0:
        return np.zeros((a.shape[0], b.shape[0]))
    area_a = np.clip(a[:, 2] - a[:, 0], 0, None) * np.clip(a[:, 3] - a[:, 1], 0, None)
    area_b = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    wh = np.clip(rb - lt, 0, None)
    inter = wh[..., 0] * wh[..., 1]
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
    return iou


def _boxes(x: Any, name: str) -> np.ndarray:
    from leafkit.detect.metrics import xyxy_array  # numpy only: no torch

    return xyxy_array(x, name)


@dataclass(frozen=True)
class Assignment:
    """An optimal one-to-one assignment between items of A and items of B.

    ``pairs`` is (K, 2) int (index in A, index in B); ``scores`` (K,) is the IoU
    (boxes) or |difference| in degrees (angles) of each pair.  ``unmatched_a`` and
    ``unmatched_b`` list every item left without a partner.
    """

    pairs: np.ndarray
    scores: np.ndarray
    unmatched_a: np.ndarray
    unmatched_b: np.ndarray


def _assign(cost: np.ndarray, keep: np.ndarray | None, score: np.ndarray) -> Assignment:
    from scipy.optimize import linear_sum_assignment

    n, m = cost.shape
    if n == 0 or m == 0:
        rows = cols = np.zeros(0, dtype=int)
    else:
        rows, cols = linear_sum_assignment(cost)
        if keep is not None:
            ok = keep[rows, cols]
            rows, cols = rows[ok], cols[ok]
    pairs = np.stack([rows, cols], axis=1).astype(int) if rows.size else np.zeros((0, 2), dtype=int)
    return Assignment(
        pairs=pairs,
        scores=score[rows, cols] if rows.size else np.zeros(0),
        unmatched_a=np.setdiff1d(np.arange(n), rows).astype(int),
        unmatched_b=np.setdiff1d(np.arange(m), cols).astype(int),
    )


def match_boxes(pred_boxes: Any, truth_boxes: Any, iou_threshold: float = 0.5) -> Assignment:
    """Match predicted boxes (N, 4) to truth boxes (M, 4) by maximum total IoU.

    ``scipy.optimize.linear_sum_assignment`` on -IoU; a pair with IoU below
    ``iou_threshold`` is not a match and both boxes count as unmatched.
    """
    if not is_real(iou_threshold) or not 0 <= float(iou_threshold) <= 1:
        raise InvalidParameter(f"iou_threshold must be in [0, 1], got {iou_threshold!r}")
    iou = box_iou(pred_boxes, truth_boxes)
    keep = iou >= float(iou_threshold)
    if iou_threshold > 0:
        keep &= iou > 0
    return _assign(-iou, keep, iou)


def match_angles(estimated_deg: Any, truth_deg: Any, max_error_deg: float | None = None) -> Assignment:
    """Match estimated angles (N,) to truth angles (M,) minimising the total |difference|.

    Rolling angles (0..180°, the normal oriented towards the camera) are not
    periodic, so the cost is the plain absolute difference.  Every estimate is
    paired when N <= M (and every truth when N >= M); ``max_error_deg``, if
    given, leaves pairs further apart than that unmatched: the assignment pairs as
    many angles within it as it can, then minimises their total |difference| (it is
    not the unconstrained optimum with its far pairs dropped afterwards).

    The total |difference| often has several optimal assignments (two estimates
    both below two truths: either pairing gives the same sum); the one with the
    smaller sum of squared differences is taken -- in one dimension the
    order-preserving one.  Ties of both sums (truth 10°, estimates 0° and 20°) are
    broken on the sorted angles, so the pairs, and every statistic computed from
    them, do not depend on the order the angles are given in.
    """
    try:
        e = np.asarray(estimated_deg, dtype=float)
        t = np.asarray(truth_deg, dtype=float)
    except (TypeError, ValueError):
        raise InvalidParameter("angles to match: expected numbers (degrees)") from None
    if e.ndim > 1 or t.ndim > 1:  # flattening would pair angles of different rows
        raise InvalidParameter(f"angles to match must be 1-D, got shapes {e.shape} and {t.shape}")
    e, t = e.ravel(), t.ravel()
    if not (np.isfinite(e).all() and np.isfinite(t).all()):
        raise InvalidParameter("angles to match: expected finite values, got NaN or infinity")
    _check_rolling("estimated", e)
    _check_rolling("truth", t)
    if max_error_deg is not None:
        max_error_deg = number("max_error_deg", max_error_deg, 0.0, low_open=True)
    # the assignment runs on the sorted angles, so that exact ties are resolved on the values alone
    oe, ot = np.argsort(e, kind="stable"), np.argsort(t, kind="stable")
    diff = np.abs(e[oe][:, None] - t[ot][None, :])
    # ties of the total |difference| broken by the sum of squares (at most 180^2 * 1e-9 = 3e-5 deg per
    # pair, far below any real difference between two assignments' totals)
    cost = diff + 1e-9 * diff**2
    keep = None
    if max_error_deg is not None:
        keep = diff <= max_error_deg
        # a pair outside the gate costs more than any set of pairs inside it: the most pairs within it first
        cost = np.where(keep, cost, 200.0 * (min(diff.shape) + 1))
    a = _assign(cost, keep, diff)
    pairs = np.stack([oe[a.pairs[:, 0]], ot[a.pairs[:, 1]]], axis=1).astype(int) if len(a.pairs) else a.pairs
    order = np.argsort(pairs[:, 0], kind="stable")  # in estimate order, as linear_sum_assignment gives them
    return Assignment(
        pairs=pairs[order],
        scores=a.scores[order],
        unmatched_a=np.sort(oe[a.unmatched_a]).astype(int),
        unmatched_b=np.sort(ot[a.unmatched_b]).astype(int),
    )


# --------------------------------------------------------------------------- frames


def _get(obj: Any, name: str, default: Any = None) -> Any:
    if isinstance(obj, Mapping):
        return obj.get(name, default)
    return getattr(obj, name, default)


def _truth_leaves(truth: Any, targets_only: bool, where: str = "") -> list[Mapping[str, Any]]:
    at = f"{where}: " if where else ""
    leaves = truth.get("leaves") if isinstance(truth, Mapping) else truth
    if leaves is None or isinstance(leaves, str | bytes | Mapping) or not isinstance(leaves, Iterable):
        raise FileFormatError(f"{at}truth: expected a mapping with a 'leaves' list, found {type(leaves).__name__}")
    leaves = list(leaves)
    check_truth({"leaves": leaves}, f"{at}truth")  # each box, segment angle and flag, before any is used
    out = []
    for leaf in leaves:
        if targets_only and not leaf.get("target", True):
            continue
        out.append(leaf)
    return out


def check_truth(truth: Any, where: str = "truth") -> Mapping[str, Any]:
    """``truth`` if it is a frame's truth as :func:`match_frame` reads it, else FileFormatError naming ``where``.

    A mapping with a ``leaves`` list; each leaf a mapping with ``box`` (4 finite numbers) and
    ``segments`` (a list of mappings with a finite ``rolling_angle_deg``); ``n_pixels``,
    ``view_angle_deg``, ``distance_m`` and ``visible_fraction``, where present, numbers.
    """
    if not isinstance(truth, Mapping):
        raise FileFormatError(f"{where}: expected a JSON object with a 'leaves' list, found a {type(truth).__name__}")
    leaves = truth.get("leaves")
    if not isinstance(leaves, list):
        raise FileFormatError(f"{where}: expected a 'leaves' list, found {type(leaves).__name__}")

    def is_number(x: Any, none: bool = False) -> bool:
        if x is None:
            return none
        try:
            return not isinstance(x, bool | str) and math.isfinite(float(x))
        except (TypeError, ValueError):
            return False

    for i, leaf in enumerate(leaves):
        if not isinstance(leaf, Mapping) or "box" not in leaf or "segments" not in leaf:
            raise FileFormatError(f"{where}: leaf {i}: expected keys 'box' and 'segments', found {leaf!r:.80}")
        box = leaf["box"]
        if not isinstance(box, list | tuple | np.ndarray) or len(box) != 4 or not all(is_number(v) for v in box):
            raise FileFormatError(
                f"{where}: leaf {i}: 'box' must be 4 finite numbers [x1, y1, x2, y2], found {box!r:.80}"
            )
        for key, none in (("distance_m", True), ("visible_fraction", False)):
            if key in leaf and not is_number(leaf[key], none):
                raise FileFormatError(f"{where}: leaf {i}: {key!r} must be a number, found {leaf[key]!r:.40}")
        if not isinstance(leaf.get("target", True), bool):  # "false" would read as true
            raise FileFormatError(f"{where}: leaf {i}: 'target' must be true or false, found {leaf['target']!r:.40}")
        segs = leaf["segments"]
        if not isinstance(segs, list | tuple):
            raise FileFormatError(f"{where}: leaf {i}: 'segments' must be a list, found {type(segs).__name__}")
        for j, sg in enumerate(segs):
            if not isinstance(sg, Mapping) or not is_number(sg.get("rolling_angle_deg")):
                raise FileFormatError(
                    f"{where}: leaf {i}, segment {j}: expected a finite 'rolling_angle_deg', found {sg!r:.80}"
                )
            for key, none in (("n_pixels", False), ("view_angle_deg", True)):
                if key in sg and not is_number(sg[key], none):
                    raise FileFormatError(
                        f"{where}: leaf {i}, segment {j}: {key!r} must be a number, found {sg[key]!r:.40}"
                    )
    return truth


def _check_rule(
    *,
    iou_threshold: Any = 0.5,
    min_segment_pixels: Any = 0,
    min_weight: Any = 0.0,
    max_distance_m: Any = None,
    min_visible_fraction: Any = None,
    pairing: Any = "all",
    merge_within_deg: Any = 0.0,
    max_view_deg: Any = None,
) -> None:
    """InvalidParameter for a scoring threshold out of range (NaN would turn a test off silently)."""
    number("iou_threshold", iou_threshold, 0.0, 1.0)
    number("min_segment_pixels", min_segment_pixels, 0, integer=True)
    number("min_weight", min_weight, 0.0, 1.0)
    number("max_distance_m", max_distance_m, 0.0, low_open=True, none=True)
    number("min_visible_fraction", min_visible_fraction, 0.0, 1.0, none=True)
    if pairing not in ("all", "heaviest"):
        raise InvalidParameter(f"pairing must be 'all' or 'heaviest', got {pairing!r}")
    number("merge_within_deg", merge_within_deg, 0.0)
    number("max_view_deg", max_view_deg, 0.0, 180.0, none=True)


@dataclass
class FrameMatch:
    """The comparison of one frame's estimates with its truth.

    ``rows`` has one dict per matched (truth segment, estimated angle) pair:
    frame, truth_leaf (index among the frame's target truth leaves), box_index
    (the estimate's box), segment, truth_deg, computed_deg, iou.

    Counts: ``n_truth_leaves`` are the scored leaves (the recall's denominator);
    target leaves outside the scoring rule are ``n_excluded_far`` /
    ``n_excluded_occluded``, and an estimate whose box matches one of them is
    ``n_estimates_on_excluded`` (a right detection that is not scored, neither a
    match nor a false positive).  The scored leaves' truth segments are
    ``n_truth_segments`` (scored parts, after merging) + ``n_hidden_segments``
    (too few pixels) + ``n_edge_on_segments`` (seen edge-on) + ``n_merged_segments``
    (merged into another part of the same leaf).
    """

    frame: str
    rows: list[dict[str, Any]]
    n_truth_leaves: int
    n_estimates: int
    n_matched_leaves: int
    n_false_positives: int
    n_missed_leaves: int
    n_failed_estimates: int
    n_truth_segments: int
    n_matched_segments: int
    n_extra_angles: int
    n_hidden_segments: int = 0
    n_merged_segments: int = 0
    n_edge_on_segments: int = 0
    n_minor_angles: int = 0
    n_excluded_far: int = 0
    n_excluded_occluded: int = 0
    n_estimates_on_excluded: int = 0

    def counts(self) -> dict[str, int]:
        return {k: v for k, v in asdict(self).items() if k.startswith("n_")}


def merge_parts(segments: Sequence[Mapping[str, Any]], within_deg: float = 0.0) -> list[dict[str, Any]]:
    """Truth segments of one leaf whose rolling angles chain within ``within_deg`` as one part.

    A method that reads angles cannot tell apart two parts a few degrees apart, and
    any angle between them is right for both; a person with a protractor would
    measure them as one.  The part keeps the largest segment's fields (``index``,
    ``view_angle_deg``...) with ``n_pixels`` summed, ``rolling_angle_deg`` the
    pixel-weighted mean and ``merged`` the indices it holds.  ``within_deg = 0``
    merges nothing.  The rule of :func:`leafkit.fusion.synthetic.segment_errors`'s
    ``merge_within_deg``.
    """
    if within_deg < 0:
        raise InvalidParameter(f"merge_within_deg must be >= 0, got {within_deg!r}")
    order = sorted(range(len(segments)), key=lambda i: float(segments[i]["rolling_angle_deg"]))
    groups: list[list[int]] = []
    for i in order:
        a = float(segments[i]["rolling_angle_deg"])
        if groups and within_deg > 0 and a - float(segments[groups[-1][-1]]["rolling_angle_deg"]) < within_deg:
            groups[-1].append(i)
        else:
            groups.append([i])
    out: list[tuple[int, dict[str, Any]]] = []
    for g in groups:
        px = [int(segments[i].get("n_pixels", 1)) for i in g]
        main = g[int(np.argmax(px))]
        part = {**segments[main], "merged": [segments[i].get("index", i) for i in g]}
        if len(g) > 1:
            part["n_pixels"] = sum(px)
            angles = [float(segments[i]["rolling_angle_deg"]) for i in g]
            part["rolling_angle_deg"] = float(np.dot(angles, px) / sum(px))
        out.append((main, part))
    return [part for _, part in sorted(out, key=lambda t: t[0])]


def leaf_exclusion(
    leaf: Mapping[str, Any], max_distance_m: float | None = None, min_visible_fraction: float | None = None
) -> str | None:
    """Why a truth leaf is not scored: ``"far"``, ``"occluded"``, or ``None`` (it is scored).

    ``"far"``: its ``distance_m`` (median depth of its visible parts) is above
    ``max_distance_m``, or unknown; ``"occluded"``: its ``visible_fraction`` is
    below ``min_visible_fraction``.  ``None`` limits skip the test; a leaf without
    the key passes it.  With the defaults of :func:`synthetic_field_evaluation`
    the scored target leaves are those of :func:`leafkit.fusion.synthetic.select_leaves`.
    """
    if max_distance_m is not None:
        d = leaf.get("distance_m", 0.0)
        if d is None or float(d) > float(max_distance_m):
            return "far"
    if min_visible_fraction is not None and float(leaf.get("visible_fraction", 1.0)) < float(min_visible_fraction):
        return "occluded"
    return None


def match_frame(
    estimates: Sequence[Any],
    boxes: Any,
    truth: Any,
    *,
    frame: str = "",
    iou_threshold: float = 0.5,
    targets_only: bool = True,
    max_angle_error_deg: float | None = None,
    min_segment_pixels: int = 0,
    min_weight: float = 0.0,
    max_distance_m: float | None = None,
    min_visible_fraction: float | None = None,
    pairing: str = "all",
    merge_within_deg: float = 0.0,
    max_view_deg: float | None = None,
) -> FrameMatch:
    """Match one frame's leaf estimates to its truth leaves and their segments.

    Parameters
    ----------
    estimates : sequence of LeafEstimate (or mappings) with ``angles_deg`` and ``status``,
        one per box, in the order of ``boxes``.
    boxes : (N, 4) xyxy, the boxes the estimates were computed in.
    truth : the frame's truth (a mapping with ``leaves``; each leaf has ``box``,
        ``target`` and ``segments`` with ``rolling_angle_deg``) or the list of leaves.
    iou_threshold : minimum IoU of a box match.
    targets_only : evaluate only the truth leaves marked ``target`` (the leaves
        the detector is trained to find); others are ignored.
    max_angle_error_deg : optional gate on angle pairs (see :func:`match_angles`).
    min_segment_pixels : truth segments that show fewer colour pixels than this
        (their ``n_pixels``) are not evaluated: no camera can measure a part of a leaf
        it does not see.  They are counted in ``n_hidden_segments``.
    min_weight : estimated angles whose mixture weight is below this are minor
        components (a few stray points), not leaf parts; they are not matched and are
        counted in ``n_minor_angles``.  Estimates without weights keep every angle.
    max_distance_m, min_visible_fraction : the leaves scored (:func:`leaf_exclusion`).
        Boxes are matched to every target leaf, so a box on an excluded leaf is
        neither a false positive nor scored: it is counted in ``n_estimates_on_excluded``,
        the leaf in ``n_excluded_far`` / ``n_excluded_occluded``.  The same rule holds
        for truth and detector boxes.  Default: every target leaf is scored.
    pairing : ``"all"`` (default) pairs a leaf's parts with any of its estimated angles
        (minimum total difference); ``"heaviest"`` only with its k heaviest mixture means,
        k = its number of scored parts (the others count as extra angles).  With more
        means than parts, "all" lets each part take its nearest mean.
    merge_within_deg : a scored leaf's segments whose angles chain within this are one
        part (:func:`merge_parts`), counted in ``n_merged_segments``; 0 merges nothing.
    max_view_deg : parts whose normal is more than this from the line of sight
        (``view_angle_deg``, seen edge-on) are not scored, counted in
        ``n_edge_on_segments``; ``None`` scores them.
    """
    _check_rule(
        iou_threshold=iou_threshold, min_segment_pixels=min_segment_pixels, min_weight=min_weight,
        max_distance_m=max_distance_m, min_visible_fraction=min_visible_fraction, pairing=pairing,
        merge_within_deg=merge_within_deg, max_view_deg=max_view_deg,
    )  # fmt: skip
    boxes = _boxes(boxes, "estimate boxes")
    if len(estimates) != boxes.shape[0]:
        raise InvalidParameter(f"estimates: expected one per box ({boxes.shape[0]}), got {len(estimates)}")
    leaves = _truth_leaves(truth, targets_only, f"frame {frame}" if frame else "")
    why = [leaf_exclusion(leaf, max_distance_m, min_visible_fraction) for leaf in leaves]
    scored = [w is None for w in why]
    truth_boxes = np.array([leaf["box"] for leaf in leaves], dtype=float).reshape(-1, 4)
    bm = match_boxes(boxes, truth_boxes, iou_threshold)
    rows: list[dict[str, Any]] = []

    segments: list[list[Mapping[str, Any]]] = []
    n_hidden = n_merged = n_edge_on = 0
    for leaf, ok in zip(leaves, scored, strict=True):
        if not ok:
            segments.append([])
            continue
        seen = [sg for sg in leaf["segments"] if int(sg.get("n_pixels", 1)) > 0]
        parts = merge_parts(seen, merge_within_deg)
        n_merged += len(seen) - len(parts)
        big = [sg for sg in parts if int(sg.get("n_pixels", min_segment_pixels)) >= min_segment_pixels]
        n_hidden += len(leaf["segments"]) - len(seen) + len(parts) - len(big)
        keep = [
            sg
            for sg in big
            if max_view_deg is None or sg.get("view_angle_deg") is None or sg["view_angle_deg"] <= max_view_deg
        ]
        n_edge_on += len(big) - len(keep)
        segments.append(keep)
    n_truth_segments = sum(len(sg) for sg in segments)
    n_matched_segments = n_extra = n_failed = n_minor = n_on_excluded = n_matched_leaves = 0
    matched_truth = set()
    for (bi, ti), iou in zip(bm.pairs, bm.scores, strict=True):
        matched_truth.add(int(ti))
        if not scored[ti]:
            n_on_excluded += 1
            continue
        n_matched_leaves += 1
        est = estimates[bi]
        a = _get(est, "angles_deg", None)
        w = _get(est, "weights", None)
        at = f"{f'frame {frame}, ' if frame else ''}estimate {int(bi)}"
        try:
            angles = np.asarray(a if a is not None else [], dtype=float).ravel()
            w = np.asarray(w if w is not None else [], dtype=float).ravel()
        except (TypeError, ValueError):
            raise InvalidParameter(f"{at}: angles_deg and weights must be numbers") from None
        if not np.isfinite(angles).all():
            raise InvalidParameter(f"{at}: angles_deg must be finite, got {angles.tolist()}")
        if w.size and w.size != angles.size:  # a weight filter or "heaviest" on the wrong angles
            raise InvalidParameter(f"{at}: {w.size} weights for {angles.size} angles_deg; expected one per angle")
        if angles.size == 0:  # fusion found no leaf surface in the box (status says why)
            n_failed += 1
        segs = segments[ti]
        truth_deg = np.array([float(s["rolling_angle_deg"]) for s in segs])
        if min_weight > 0 and w.size == angles.size:
            n_minor += int(np.count_nonzero(w < min_weight))
            keep = w >= min_weight
            angles, w = angles[keep], w[keep]
        if pairing == "heaviest" and w.size == angles.size and angles.size > truth_deg.size:
            heavy = np.sort(np.argsort(-w, kind="stable")[: truth_deg.size])
            n_extra += angles.size - heavy.size
            angles = angles[heavy]
        am = match_angles(angles, truth_deg, max_angle_error_deg)
        n_matched_segments += len(am.pairs)
        n_extra += len(am.unmatched_a)
        for ai, si in am.pairs:
            rows.append(
                {
                    "frame": frame,
                    "truth_leaf": int(ti),
                    "box_index": int(bi),
                    "segment": int(segs[si].get("index", si)),
                    "truth_deg": float(truth_deg[si]),
                    "computed_deg": float(angles[ai]),
                    "iou": float(iou),
                }
            )
    return FrameMatch(
        frame=frame,
        rows=rows,
        n_truth_leaves=int(sum(scored)),
        n_estimates=int(boxes.shape[0]),
        n_matched_leaves=n_matched_leaves,
        n_false_positives=len(bm.unmatched_a),
        n_missed_leaves=sum(1 for i, ok in enumerate(scored) if ok and i not in matched_truth),
        n_failed_estimates=n_failed,
        n_truth_segments=n_truth_segments,
        n_matched_segments=n_matched_segments,
        n_extra_angles=n_extra,
        n_hidden_segments=n_hidden,
        n_merged_segments=n_merged,
        n_edge_on_segments=n_edge_on,
        n_minor_angles=n_minor,
        n_excluded_far=why.count("far"),
        n_excluded_occluded=why.count("occluded"),
        n_estimates_on_excluded=n_on_excluded,
    )


def summarize_matches(
    matches: Iterable[FrameMatch], *, seed: int = DEFAULT_SEED, n_resamples: int = 2000
) -> tuple[Any, dict[str, Any]]:
    """Pool frame matches into Table 5.1's layout and one metrics dict.

    Returns ``(table, metrics)``: ``table`` is a DataFrame with columns leaf
    (1.. over matched truth leaves, as in Table 5.1), frame, segment, truth_deg,
    computed_deg, error_deg; ``metrics`` has the counts, recall (matched scored
    truth leaves / scored truth leaves), recall_all_targets (every target leaf,
    excluded ones included), precision (estimates whose box matches a target leaf,
    scored or not / estimates), segment_recall (matched truth segments / all
    scored truth segments, missed leaves included), and the angle metrics
    (``None`` where no angle was matched).
    """
    import pandas as pd

    matches = list(matches)
    rows = [r for fm in matches for r in fm.rows]
    table = pd.DataFrame(
        rows, columns=["frame", "truth_leaf", "box_index", "segment", "truth_deg", "computed_deg", "iou"]
    )
    if len(table):
        key = table["frame"].astype(str) + "/" + table["truth_leaf"].astype(str)
        table.insert(0, "leaf", pd.factorize(key)[0] + 1)
    else:
        table.insert(0, "leaf", pd.Series(dtype=int))
    table["error_deg"] = table["computed_deg"] - table["truth_deg"]
    counts: dict[str, int] = {}
    for fm in matches:
        for k, v in fm.counts().items():
            counts[k] = counts.get(k, 0) + v
    counts.setdefault("n_truth_leaves", 0)
    metrics: dict[str, Any] = {"n_frames": len(matches), **counts}
    n_excluded = counts.get("n_excluded_far", 0) + counts.get("n_excluded_occluded", 0)
    metrics["n_excluded_leaves"] = n_excluded
    metrics["recall"] = _ratio(counts.get("n_matched_leaves", 0), counts.get("n_truth_leaves", 0))
    metrics["recall_all_targets"] = _ratio(
        counts.get("n_matched_leaves", 0) + counts.get("n_estimates_on_excluded", 0),
        counts.get("n_truth_leaves", 0) + n_excluded,
    )
    metrics["precision"] = _ratio(
        counts.get("n_estimates", 0) - counts.get("n_false_positives", 0), counts.get("n_estimates", 0)
    )
    metrics["segment_recall"] = _ratio(counts.get("n_matched_segments", 0), counts.get("n_truth_segments", 0))
    metrics["n_segments"] = int(len(table))
    if len(table) >= 1:
        am = angle_metrics(
            table["truth_deg"], table["computed_deg"], seed=seed, n_resamples=n_resamples,
            groups=table["leaf"] if table["leaf"].nunique() >= 2 and len(table) >= 2 else None,
        )  # fmt: skip
        metrics.update({k: v for k, v in am.to_dict().items() if k != "n"})
    else:
        metrics.update({  # the keys of angle_metrics, so that a reader of the JSON finds them either way
            "rmse_deg": None, "mae_deg": None, "bias_deg": None, "max_abs_error_deg": None, "ci95": {},
            "ci95_method": "not computed: no angle was matched", "bland_altman": {},
        })  # fmt: skip
    return table, metrics


def _ratio(a: int, b: int) -> float | None:
    return float(a) / float(b) if b else None


# --------------------------------------------------------------------------- synthetic field, end to end


def estimates_from_rows(rows: Any) -> dict[str, tuple[np.ndarray, list[dict[str, Any]]]]:
    """Group batch rows (:mod:`leafkit.batch` schema, a DataFrame or list of dicts) by frame.

    Returns ``{frame: (boxes (N, 4), estimates)}``; frame-level rows (failed,
    no_boxes) give no box.  This is how the output of ``leafkit batch`` is
    compared with truth.
    """
    import pandas as pd

    df = rows if isinstance(rows, pd.DataFrame) else pd.DataFrame(list(rows))
    out: dict[str, tuple[np.ndarray, list[dict[str, Any]]]] = {}
    if df.empty:  # no rows: no frames (a batch that wrote nothing)
        return out
    missing = [k for k in ("frame", "box_index", "box", "angles_deg", "weights", "status") if k not in df.columns]
    if missing:
        raise InvalidParameter(f"batch rows: expected the leafkit.batch columns, missing {', '.join(missing)}")
    for frame, g in df.groupby("frame", sort=False):
        g = g[g["box_index"] >= 0].sort_values("box_index")
        boxes = np.array([list(b) for b in g["box"]], dtype=float).reshape(-1, 4)
        ests = [
            {"angles_deg": list(a), "weights": list(w), "status": s}
            for a, w, s in zip(g["angles_deg"], g["weights"], g["status"], strict=True)
        ]
        out[str(frame)] = (boxes, ests)
    return out


@dataclass
class FieldEvaluation:
    """Result of :func:`synthetic_field_evaluation`.

    ``tables[source]`` is Table 5.1's layout (leaf, frame, segment, truth_deg,
    computed_deg, error_deg) for each box source ("truth_boxes", "detector_boxes");
    ``metrics`` is one JSON-ready dict (``synthetic: true``); ``failed`` lists frames
    whose processing failed, with the error.
    """

    tables: dict[str, Any]
    metrics: dict[str, Any]
    matches: dict[str, list[FrameMatch]]
    failed: dict[str, list[str]]


def default_detector_path() -> Path:
    """Where notebook 04 leaves the quick detector: ``reports/detection/model.pt``."""
    from leafkit import paths

    return paths.reports_dir() / "detection" / "model.pt"


def synthetic_field_evaluation(
    dataset_dir: str | Path | None = None,
    *,
    split: str = "test",
    n_frames: int = 8,
    seed: int = 2021,
    detector: str | Path | bool | None = None,
    iou_threshold: float = 0.5,
    score_threshold: float | None = None,
    min_segment_pixels: int = DEFAULT_MIN_SEGMENT_PIXELS,
    min_weight: float = DEFAULT_MIN_WEIGHT,
    max_distance_m: float | None = DEFAULT_MAX_DISTANCE_M,
    min_visible_fraction: float | None = DEFAULT_MIN_VISIBLE_FRACTION,
    pairing: str = "all",
    merge_within_deg: float = DEFAULT_MERGE_WITHIN_DEG,
    max_view_deg: float | None = DEFAULT_MAX_VIEW_DEG,
    n_resamples: int = 2000,
    client: Any = None,
    progress: bool = True,
) -> FieldEvaluation:
    """The end-to-end field test on synthetic frames: render, boxes, fusion, match against truth.

    Parameters
    ----------
    dataset_dir : a dataset in the synthetic layout; default a field data set
        rendered (once) under ``data/generated/field_eval_s<seed>_n<n_frames>``
        with a seed no training set uses.
    split : the split to evaluate (default "test"; a rendered field data set puts
        every frame in it, so none of it can have been used in training).
    n_frames : frames to render / evaluate.
    detector : weights path; ``None`` takes :func:`default_detector_path` when it
        exists (else detector boxes are skipped and ``detector_boxes`` is reported as
        missing); ``False`` evaluates truth boxes only.
    iou_threshold : minimum IoU of a detection to match a truth leaf.
    score_threshold : detector score threshold; ``None``: the detector's operating point
        (:func:`leafkit.batch.detector_operating_point`, 0.5 for checkpoints without one).
    min_segment_pixels : segments of a scored leaf seen by fewer colour pixels are not
        scored (counted as hidden), see :func:`match_frame`.
    min_weight : mixture components lighter than this are not matched (counted as
        minor), see :func:`match_frame`; default 0, every mixture mean.
    max_distance_m, min_visible_fraction : target leaves farther or less visible are
        not scored, only counted (:func:`leaf_exclusion`); ``None`` scores them all.
        The defaults (0.8 m, 0.8, with ``min_segment_pixels`` 400) are the population
        of :func:`leafkit.fusion.synthetic.select_leaves` / ``segment_errors``.
    pairing : ``"all"`` or ``"heaviest"`` mixture means per leaf, see :func:`match_frame`;
        ``metrics["rmse_deg_<source>_heaviest"]`` gives the heaviest pairing's RMSE either way,
        from the same estimates.
    merge_within_deg, max_view_deg : parts a few degrees apart are one part; parts seen
        edge-on are not scored (counted), see :func:`match_frame`.
    client : a dask client to run the frames on (:func:`leafkit.batch.run_batch`
        semantics); default: one after another in this process.

    Both box sources go through :class:`leafkit.batch.FusionStep`, the same
    per-frame function ``leafkit batch`` runs.  A threshold out of range (NaN included)
    is an InvalidParameter, a truth file that is not valid JSON or not a frame's truth a
    FileFormatError naming it.  A frame whose processing fails is counted
    (``frames_failed_<source>``) and listed with its error (``failed``,
    ``metrics["failed_frames"]``), not scored.
    """
    import tempfile

    from leafkit import batch, paths
    from leafkit.errors import DataNotFound

    n_frames = number("n_frames", n_frames, 1, integer=True)
    seed = number("seed", seed, 0, integer=True)  # a scene seed: an integer, not a Generator
    number("n_resamples", n_resamples, 100, integer=True)
    number("score_threshold", score_threshold, 0.0, 1.0, none=True)
    _check_rule(
        iou_threshold=iou_threshold, min_segment_pixels=min_segment_pixels, min_weight=min_weight,
        max_distance_m=max_distance_m, min_visible_fraction=min_visible_fraction, pairing=pairing,
        merge_within_deg=merge_within_deg, max_view_deg=max_view_deg,
    )  # fmt: skip
    if dataset_dir is None:
        from leafkit import synth

        dataset_dir = paths.generated_dir() / f"field_eval_s{seed}_n{n_frames}"
        synth.ensure_dataset(dataset_dir, n=int(n_frames), seed=int(seed), split=(0, int(n_frames)), progress=progress)
        split = "test"
    dataset_dir = Path(dataset_dir)
    refs = batch.dataset_frames(dataset_dir, split)[: int(n_frames)]
    truths = {}
    for r in refs:
        tp = Path(r.source) / "truth" / str(r.split) / f"{r.name}.json"
        if not tp.exists():
            raise FileFormatError(f"frame {r.frame}: no truth file {tp}; the synthetic field test needs truth")
        from leafkit.io.dataset import read_truth

        truths[r.frame] = check_truth(read_truth(tp), f"truth file {tp}")
    # a dataset of one's own (hand-written truth) is not synthetic unless it says so; and the keys a
    # scoring test reads may be missing there: such leaves and parts pass the test, and are counted
    try:
        from leafkit.io.dataset import read_data_yaml

        declared = read_data_yaml(dataset_dir).get("synthetic")
    except (DataNotFound, FileFormatError):
        declared = None
    synthetic = declared if isinstance(declared, bool) else bool(truths) and all(
        t.get("synthetic") is True for t in truths.values())
    unchecked = {"distance_m": 0, "visible_fraction": 0, "n_pixels": 0, "view_angle_deg": 0}
    for t in truths.values():
        for leaf in _truth_leaves(t, targets_only=True):
            unchecked["distance_m"] += "distance_m" not in leaf and max_distance_m is not None
            unchecked["visible_fraction"] += "visible_fraction" not in leaf and min_visible_fraction is not None
            for sg in leaf.get("segments", []):
                unchecked["n_pixels"] += "n_pixels" not in sg and min_segment_pixels > 0
                unchecked["view_angle_deg"] += sg.get("view_angle_deg") is None and max_view_deg is not None

    weights: Path | None
    if detector is False:
        weights = None
    elif detector is None or detector is True:
        weights = default_detector_path()
        if not weights.exists():
            if detector is True:
                raise DataNotFound(f"detector weights {weights} do not exist (run notebook 04 or `leafkit train`)")
            weights = None
    else:
        weights = Path(detector)
        if not weights.is_file():
            found = "a folder" if weights.is_dir() else "nothing"
            raise DataNotFound(f"detector weights {weights}: expected a weights file (`leafkit train`), found {found}")
    steps = {"truth_boxes": batch.FusionStep(boxes="truth")}
    if weights is not None:
        steps["detector_boxes"] = batch.FusionStep(boxes=str(weights), score_threshold=score_threshold)
        score_threshold = steps["detector_boxes"].threshold()

    tables: dict[str, Any] = {}
    matches: dict[str, list[FrameMatch]] = {}
    failed: dict[str, list[str]] = {}
    metrics: dict[str, Any] = {
        "synthetic": synthetic,
        "unchecked": {k: int(v) for k, v in unchecked.items()},
        "dataset": str(dataset_dir),
        "split": split,
        "n_frames": len(refs),
        "seed": int(seed),
        "iou_threshold": float(iou_threshold),
        "min_segment_pixels": int(min_segment_pixels),
        "min_weight": float(min_weight),
        "max_distance_m": None if max_distance_m is None else float(max_distance_m),
        "min_visible_fraction": None if min_visible_fraction is None else float(min_visible_fraction),
        "pairing": pairing,
        "merge_within_deg": float(merge_within_deg),
        "max_view_deg": None if max_view_deg is None else float(max_view_deg),
        "detector": None if weights is None else str(weights),
        "score_threshold": None if weights is None else float(score_threshold),
        "box_sources": list(steps),
    }
    for source, step in steps.items():
        if client is None:
            rows = batch.run_sequential(refs, step, progress=progress)
        else:
            with tempfile.TemporaryDirectory() as tmp:
                batch.run_batch(refs, step, Path(tmp) / "rows", client=client, progress=progress)
                rows = batch.read_results(Path(tmp) / "rows")
        failed[source] = [
            f"{f}: {batch.first_line(e)}" for f, e in rows.loc[rows.status == "failed", ["frame", "error"]].values
        ]
        per_frame = estimates_from_rows(rows)

        def match_all(how: str, per_frame=per_frame) -> list[FrameMatch]:
            fms = []
            for r in refs:
                boxes, ests = per_frame.get(r.frame, (np.zeros((0, 4)), []))
                fms.append(
                    match_frame(
                        ests,
                        boxes,
                        truths[r.frame],
                        frame=r.frame,
                        iou_threshold=iou_threshold,
                        min_segment_pixels=min_segment_pixels,
                        min_weight=min_weight,
                        max_distance_m=max_distance_m,
                        min_visible_fraction=min_visible_fraction,
                        pairing=how,
                        merge_within_deg=merge_within_deg,
                        max_view_deg=max_view_deg,
                    )  # fmt: skip
                )
            return fms

        fms = match_all(pairing)
        table, met = summarize_matches(fms, seed=seed, n_resamples=n_resamples)
        # the stricter reading from the same estimates: each part against its leaf's k heaviest angles only
        met_h = met if pairing == "heaviest" else summarize_matches(match_all("heaviest"), seed=seed, n_resamples=100)[1]
        metrics[f"rmse_deg_{source}_heaviest"] = met_h.get("rmse_deg")
        tables[source], matches[source] = table, fms
        metrics[f"rmse_deg_{source}"] = met.get("rmse_deg")
        metrics[f"mae_deg_{source}"] = met.get("mae_deg")
        metrics[f"bias_deg_{source}"] = met.get("bias_deg")
        metrics[f"ci95_rmse_deg_{source}"] = met.get("ci95", {}).get("rmse_deg")
        metrics[f"n_segments_{source}"] = met["n_segments"]
        metrics[f"segment_recall_{source}"] = met["segment_recall"]
        metrics[f"frames_failed_{source}"] = len(failed[source])
        metrics[source] = met
    metrics["failed_frames"] = {source: list(f) for source, f in failed.items()}
    if "detector_boxes" not in steps:
        for key in ("rmse_deg", "mae_deg", "bias_deg", "ci95_rmse_deg", "n_segments", "segment_recall"):
            metrics[f"{key}_detector_boxes"] = None
        metrics["rmse_deg_detector_boxes_heaviest"] = None
        metrics["detector_boxes_missing"] = (
            "not requested (detector=False)"
            if detector is False
            else f"no detector weights at {default_detector_path()}"
        )
    tm = metrics["truth_boxes"]
    metrics["n_segments"] = tm["n_segments"]
    metrics["n_truth_segments"] = tm.get("n_truth_segments", 0)
    metrics["n_truth_leaves"] = tm.get("n_truth_leaves", 0)
    metrics["n_excluded_leaves"] = tm.get("n_excluded_leaves", 0)
    metrics["n_excluded_far"] = tm.get("n_excluded_far", 0)
    metrics["n_excluded_occluded"] = tm.get("n_excluded_occluded", 0)
    metrics["n_hidden_segments"] = tm.get("n_hidden_segments", 0)
    metrics["n_merged_segments"] = tm.get("n_merged_segments", 0)
    metrics["n_edge_on_segments"] = tm.get("n_edge_on_segments", 0)
    dm = metrics.get("detector_boxes")
    metrics["recall"] = dm["recall"] if dm else None
    metrics["recall_all_targets"] = dm["recall_all_targets"] if dm else None
    metrics["precision"] = dm["precision"] if dm else None
    return FieldEvaluation(tables=tables, metrics=metrics, matches=matches, failed=failed)
