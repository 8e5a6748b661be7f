"""Shared fixtures.  Each test module owns its own area; these are the few that cross areas."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from leafkit import paths


@pytest.fixture
def reference_leaves() -> Path:
    """The real leaf clouds beside the checkout (../shared/reference/leaves); skip when absent."""
    root = paths.reference_leaves_dir()
    if not root.is_dir() or not any(root.glob("*/*.txt")):
        pytest.skip(f"reference leaf clouds not found at {root} (set LEAFKIT_REFERENCE_LEAVES to their folder)")
    return root


@pytest.fixture
def thesis_text() -> str:
    """The thesis's text beside the checkout (../shared/thesis.txt, or $LEAFKIT_THESIS_TEXT); skip when absent."""
    path = Path(os.environ.get("LEAFKIT_THESIS_TEXT") or paths.repo_root().parent / "shared" / "thesis.txt")
    if not path.is_file():
        pytest.skip(f"the thesis's text is not at {path} (set LEAFKIT_THESIS_TEXT to it)")
    return path.read_text(encoding="utf-8", errors="replace")


@pytest.fixture
def tmp_reports(tmp_path, monkeypatch) -> Path:
    """Point leafkit.paths.reports_dir() (and child processes) at a fresh folder."""
    out = tmp_path / "reports"
    out.mkdir()
    monkeypatch.setenv("LEAFKIT_REPORTS", str(out))
    return out


@pytest.fixture(autouse=True)
def _quiet_env(monkeypatch):
    """Tests never open windows and never use a GPU by accident."""
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("TQDM_DISABLE", os.environ.get("TQDM_DISABLE", "1"))


@pytest.fixture
def lock_held_elsewhere():
    """``with lock_held_elsewhere(folder):`` the folder's leafkit lock is held by another thread, as a
    second run (another process) would hold it; a thread of its own, since the lock is re-entrant."""
    import contextlib
    import threading

    from leafkit.fsutil import folder_lock

    @contextlib.contextmanager
    def hold(folder):
        locked, release = threading.Event(), threading.Event()

        def run():
            with folder_lock(folder):
                locked.set()
                release.wait(60)

        t = threading.Thread(target=run, daemon=True)
        t.start()
        assert locked.wait(30)
        try:
            yield
        finally:
            release.set()
            t.join(30)

    return hold


@pytest.fixture(scope="module")
def client():
    """A dask LocalCluster in this process (2 workers of one thread) for one test module's batches."""
    from distributed import Client, LocalCluster

    with (
        LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cluster,
        Client(cluster) as c,
    ):
        yield c
