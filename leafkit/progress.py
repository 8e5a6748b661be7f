"""Progress bars: tqdm's (a widget in Jupyter, text elsewhere), off where ``TQDM_DISABLE`` says so.

tqdm reads ``TQDM_DISABLE`` for its text bars, but its Jupyter widget bar does not; ``leafkit
reproduce`` sets it for the report kernels, whose saved notebooks would otherwise show every
bar frozen at 0 %.  Every long-running leafkit call makes its bar through :func:`tqdm` here.
"""

from __future__ import annotations

import os


def disabled_by_env() -> bool:
    return os.environ.get("TQDM_DISABLE", "").strip().lower() not in ("", "0", "false", "no")


def tqdm(*args, **kwargs):
    """``tqdm.auto.tqdm(*args, **kwargs)``, with ``disable=True`` when ``TQDM_DISABLE`` is set."""
    from tqdm.auto import tqdm as _tqdm

    if disabled_by_env():
        kwargs["disable"] = True
    return _tqdm(*args, **kwargs)


__all__ = ["disabled_by_env", "tqdm"]
