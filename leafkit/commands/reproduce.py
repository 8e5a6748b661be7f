"""``leafkit reproduce``: run the notebooks into reports/ (see leafkit.reproduce)."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser(
        "reproduce",
        help="run the notebooks with papermill into reports/ and build reports/index.html",
        description="Execute notebooks/*.ipynb in order into reports/ (executed notebook + HTML page each) "
        "and rebuild reports/index.html. Exits 1 and names the notebook and cell when one fails.",
    )
    p.add_argument("--only", nargs="+", metavar="NAME", help="run only these notebooks (e.g. 01, 01_sizing, sizing)")
    p.add_argument("--mode", choices=("smoke", "quick", "thesis"), default="quick", help="parameter set (default quick)")
    p.add_argument("--out", default=None, help="reports folder: the executed notebooks, their pages and the figures and metrics they write (default reports/, or $LEAFKIT_REPORTS); the synthetic data sets they render stay in data/generated/ (or $LEAFKIT_GENERATED), where later runs reuse them")
    p.add_argument("--list", action="store_true", help="list the notebooks and exit")
    p.set_defaults(func=run)


def run(args) -> int:
    import sys
    from dataclasses import asdict
    from pathlib import Path

    from leafkit import paths, reproduce

    if args.list:
        for nb in reproduce.select(reproduce.list_notebooks(), args.only):
            title, figures = reproduce.notebook_meta(nb)
            print(f"{nb.stem:28s} {title}  [{', '.join(figures)}]")
        return 0
    out = Path(args.out) if args.out else paths.reports_dir()
    results = reproduce.run(args.only, mode=args.mode, out_dir=out, timeout_s=reproduce.default_timeout(args.mode))
    failed = reproduce.failures(results)
    print(f"reports: {out / 'index.html'}  ({len(results) - len(failed)} ok, {len(failed)} failed)")
    for r in failed:
        print(f"leafkit reproduce: notebook {r.name} failed {reproduce.where_failed(asdict(r))}: {r.error}",
              file=sys.stderr)
    return 1 if failed else 0
