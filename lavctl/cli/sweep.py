"""``lavctl sweep SPEC``: fly a sweep or Monte Carlo into a results table and an HTML page."""

from __future__ import annotations

import argparse

from ._args import path_arg, positive_int, add_subcommand
from ._runtime import EXIT_OK, announce_compiles

__all__ = ["add_parser", "run"]


def add_parser(sub, name: str) -> argparse.ArgumentParser:
    """Add the ``sweep`` subcommand to ``sub``; returns its parser."""
    p = add_subcommand(sub, name, "fly a sweep or Monte Carlo of varied parameters and gains into a results "
                    "table and an HTML page", """
        Every case of SPEC (flights x parameter samples x gain sets; docs/sweep-spec.md) flies
        on one compiled closed loop, on the machine's cores or a Dask cluster. Each finished
        group of cases is kept in DIR at once, so Ctrl-C or a crash loses no finished case and
        --resume continues without flying them again. DIR/results.parquet holds one row of
        metrics per case; DIR/index.html the distributions, the sensitivity ranking and the
        probability of meeting each requirement with its confidence interval.
        """, """
        lavctl sweep montecarlo.toml --out sweeps/mc
        lavctl sweep montecarlo.toml --out sweeps/mc --resume
        lavctl sweep grid.toml --scheduler tcp://10.0.0.5:8786""")
    p.add_argument("spec", type=path_arg, metavar="SPEC", help="sweep spec (TOML; docs/sweep-spec.md)")
    p.add_argument("--out", metavar="DIR", default=None, help="the sweep's folder (default: sweeps/<SPEC's name>)")
    p.add_argument("--workers", type=positive_int, metavar="N", default=None,
                   help="local worker processes (default: the machine's cores)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run the cases on this Dask scheduler (tcp://host:port) instead of locally")
    p.add_argument("--resume", action="store_true", help="continue this spec's interrupted sweep in DIR")
    p.add_argument("--no-page", action="store_true", help="write the table only, not index.html")
    return p


def run(args) -> int:
    """``lavctl sweep``: fly SPEC's cases into DIR; print the run and each gain set's probability."""
    from pathlib import Path

    from ..exploration.spec import load_spec
    from ..exploration.sweep import run_sweep
    from ..fileio import check_output_dir

    announce_compiles()
    spec = load_spec(args.spec)
    out = args.out if args.out is not None else str(Path("sweeps") / Path(args.spec).stem)
    if args.out is None:
        Path("sweeps").mkdir(exist_ok=True)
    # Rows and the page are added to DIR (the table resumes there), never the folder replaced.
    check_output_dir(out, inputs=(args.spec, spec.model), option="--out", replace=False)
    result = run_sweep(spec, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                       page=not args.no_page)
    print(result.summary())
    where = Path(out)
    print(f"wrote {where / result.table_path.name}" + (f" and {where / result.page_path.name}" if result.page_path
                                                        else ""))
    return EXIT_OK
