"""One module per ``leafkit`` command; each defines ``register(subparsers)``.

See :mod:`leafkit.cli` for the conventions (lazy imports, exit codes).
"""
