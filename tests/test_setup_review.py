"""Setup (Makefile + scripts/setup_system.sh), offline: fake interpreters and a fake PATH, no pip install."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MAKE = shutil.which("make")


def _script(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    return path


def _checkout(tmp_path: Path) -> Path:
    """The files the setup rule reads, with scripts/setup_system.sh a no-op (no apt-get in tests)."""
    repo = tmp_path / "repo"
    repo.mkdir()
    for name in ("Makefile", "environment.lock", "pyproject.toml"):
        shutil.copy(ROOT / name, repo / name)
    _script(repo / "scripts" / "setup_system.sh", "#!/bin/sh\nexit 0\n")
    return repo


def _libusb_via_sbin_ldconfig() -> bool:
    for ldconfig in ("/sbin/ldconfig", "/usr/sbin/ldconfig"):
        if os.access(ldconfig, os.X_OK):
            out = subprocess.run([ldconfig, "-p"], capture_output=True, text=True).stdout
            return "libusb-1.0.so.0" in out
    return False


@pytest.mark.skipif(
    not os.path.exists("/bin/sh") or not _libusb_via_sbin_ldconfig(), reason="needs /sbin/ldconfig listing libusb-1.0"
)
def test_setup_system_sees_libusb_with_a_non_root_path(tmp_path):
    """A non-root Debian user's PATH has no /sbin, where ldconfig is: installed libusb must still be found."""
    fakebin = tmp_path / "bin"
    fakebin.mkdir()
    for tool in ("grep", "id"):
        (fakebin / tool).symlink_to(shutil.which(tool))
    _script(fakebin / "g++", "#!/bin/sh\nexit 0\n")
    python = _script(fakebin / "python3", "#!/bin/sh\nexit 0\n")  # has ensurepip and venv
    env = {"PATH": str(fakebin), "PYTHON": str(python), "HOME": str(tmp_path)}
    res = subprocess.run(
        ["/bin/sh", str(ROOT / "scripts" / "setup_system.sh")], env=env, capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr
    assert "libusb" not in res.stderr


@pytest.mark.skipif(MAKE is None, reason="make is not installed")
def test_half_built_venv_is_made_again(tmp_path):
    """An interrupted setup leaves .venv/bin/python without pip: the next run re-creates .venv, not fails."""
    repo = _checkout(tmp_path)
    log = tmp_path / "calls.log"
    fake = _script(
        tmp_path / "python3.11",
        '#!/bin/sh\necho "$0 $*" >> "$LOG"\n'
        'if [ "$1" = -m ] && [ "$2" = venv ]; then mkdir -p "$3/bin" && cp "$0" "$3/bin/python"; fi\nexit 0\n',
    )
    _script(repo / ".venv" / "bin" / "python", '#!/bin/sh\necho "No module named pip" >&2\nexit 1\n')
    (repo / ".venv" / "stale").write_text("")
    env = {**os.environ, "LOG": str(log), "LC_ALL": "C"}
    res = subprocess.run([MAKE, "setup", f"PYTHON={fake}"], cwd=repo, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    assert not (repo / ".venv" / "stale").exists()
    calls = log.read_text()
    assert f"{fake} -m venv .venv" in calls
    assert ".venv/bin/python -m pip install" in calls and "-r environment.lock" in calls
    assert (repo / ".venv" / ".leafkit-setup").exists()
    # and a second run trusts the finished .venv
    res = subprocess.run([MAKE, "setup", f"PYTHON={fake}"], cwd=repo, env=env, capture_output=True, text=True)
    assert res.returncode == 0 and "Nothing to be done" in res.stdout


@pytest.mark.skipif(MAKE is None, reason="make is not installed")
@pytest.mark.parametrize("mode", ["bogus", "", "quick thesis"])
def test_reproduce_refuses_a_bad_mode_before_setup(tmp_path, mode):
    repo = _checkout(tmp_path)
    res = subprocess.run([MAKE, "-n", "reproduce", f"MODE={mode}"], cwd=repo, capture_output=True, text=True)
    assert res.returncode != 0
    assert "smoke, quick, thesis" in res.stderr
    assert "setup_system" not in res.stdout


@pytest.mark.skipif(MAKE is None, reason="make is not installed")
def test_reproduce_accepts_the_modes(tmp_path):
    repo = _checkout(tmp_path)
    for mode in ("smoke", "quick", "thesis"):
        res = subprocess.run([MAKE, "-n", "reproduce", f"MODE={mode}"], cwd=repo, capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
        assert f"leafkit reproduce --mode {mode}" in res.stdout


def _lock_pins() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "environment.lock").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if "==" in line:
            name, version = line.split("==", 1)
            pins[name.strip().lower().replace("_", "-").replace(".", "-")] = version.strip()
    return pins


def test_locked_packages_install_on_python_3_11_0():
    """pyproject says >= 3.11 and the README says Debian 12, whose python3.11 is 3.11.2: no pin may need more
    (soupsieve 4.1.4 needed 3.11.5).  Checked on the installed pins' metadata, offline."""
    from importlib.metadata import distributions

    from packaging.specifiers import SpecifierSet

    pins = _lock_pins()
    assert "soupsieve" in pins and "torch" in pins
    bad, seen = [], 0
    for dist in distributions():
        name = dist.metadata["Name"].lower().replace("_", "-").replace(".", "-")
        if pins.get(name) != dist.version.split("+")[0]:
            continue  # not installed from this lock (or another version): nothing to say about the pin
        seen += 1
        requires = dist.metadata.get("Requires-Python")
        if requires and not SpecifierSet(requires).contains("3.11.0", prereleases=True):
            bad.append(f"{name}=={dist.version} needs Python {requires}")
    if seen < len(pins) // 2:
        pytest.skip(f"this environment was not installed from environment.lock ({seen} of {len(pins)} pins)")
    assert not bad, bad
