"""Where leafkit's folders are.  Nothing else in the package hard-codes a path.

Every location can be moved with an environment variable, which is how tests
and field teams point leafkit elsewhere:

==========================  ==============================  ========================
function                    default                         environment variable
==========================  ==============================  ========================
:func:`repo_root`           the checkout holding leafkit/   ``LEAFKIT_ROOT``
:func:`data_dir`            ``<root>/data``                 ``LEAFKIT_DATA``
:func:`reports_dir`         ``<root>/reports``              ``LEAFKIT_REPORTS``
:func:`cad_dir`             ``<root>/cad``                  --
:func:`cad_out_dir`         ``<root>/cad/out``              ``LEAFKIT_CAD_OUT``
:func:`notebooks_dir`       ``<root>/notebooks``            ``LEAFKIT_NOTEBOOKS``
:func:`generated_dir`       ``<root>/data/generated``       ``LEAFKIT_GENERATED``
:func:`reference_leaves_dir` ``<root>/../shared/reference/leaves``  ``LEAFKIT_REFERENCE_LEAVES``
==========================  ==============================  ========================
"""

from __future__ import annotations

import os
from pathlib import Path

_PKG = Path(__file__).resolve().parent


def _env(name: str, default: Path) -> Path:
    value = os.environ.get(name)
    return Path(value).expanduser().resolve() if value else default


def repo_root() -> Path:
    """The project checkout (the folder that holds ``leafkit/``)."""
    return _env("LEAFKIT_ROOT", _PKG.parent)


def data_dir() -> Path:
    """Versioned thesis tables, matrices and calibration files."""
    return _env("LEAFKIT_DATA", repo_root() / "data")


def generated_dir() -> Path:
    """Generated data sets (synthetic scenes, extracted recordings); ignored by git."""
    return _env("LEAFKIT_GENERATED", data_dir() / "generated")


def reports_dir() -> Path:
    """Executed notebooks, HTML pages, figures and metrics written by ``make reproduce``."""
    return _env("LEAFKIT_REPORTS", repo_root() / "reports")


def notebooks_dir() -> Path:
    """The papermill notebooks, one per thesis step."""
    return _env("LEAFKIT_NOTEBOOKS", repo_root() / "notebooks")


def cad_dir() -> Path:
    """End-effector parameters (YAML) and the CQ-editor part scripts."""
    return repo_root() / "cad"


def cad_out_dir() -> Path:
    """Exported STL/STEP files."""
    return _env("LEAFKIT_CAD_OUT", cad_dir() / "out")


def reference_leaves_dir() -> Path:
    """Real leaf point clouds (MIT licence) kept beside the checkout, never inside it.

    May not exist; callers check and skip with a reason.
    """
    return _env("LEAFKIT_REFERENCE_LEAVES", repo_root().parent / "shared" / "reference" / "leaves")


def data_file(name: str) -> Path:
    """A file under :func:`data_dir`, raising DataNotFound with its path when missing."""
    from leafkit.errors import DataNotFound

    path = data_dir() / name
    if not path.exists():
        raise DataNotFound(f"data file {path} is missing (expected it in the repository's data/ folder)")
    return path
