"""`gonio fit TABLE [--format csv|curet] [--sample SPEC] [--table PATH] [--models a,b,...]
[--error-model misfit|given] [--out DIR] [--scheduler ADDRESS] [--workers N]`.

Fits measurement tables from any instrument with the same fitter as sessions (analysis.tables,
analysis.fitting.misfit) and writes the same report.json (with each measurement's theta_i, theta_r,
phi_r) and report.html.

- csv: a header row names the columns; angles in degrees; geometry theta_i, theta_r, phi_r (models'
  convention, back-scatter phi_r = 180) or theta_i, phi_i, theta_v, phi_v (lab azimuths,
  phi_r = 180 + phi_v - phi_i); value `radiance` or `brdf` (multiplied by cos theta_i); optional
  `stderr`, used as given.
- curet: a CUReT abrdf.dat with table.txt beside it (or --table); --sample N, N,M, N-M or all.

Default format: csv for *.csv, curet for *.dat. The error model is estimated from the residuals
(misfit: sd^2 = se^2 + (rel yhat)^2 + abs^2); `--error-model given` uses the stderr column alone.
One table: DIR/report.json and DIR/report.html (DIR default ./NAME-fit). Several samples: one
report per sample in DIR/sample-NN/, fitted in parallel through dask (local processes, or a
dask.distributed cluster with --scheduler), plus DIR/summary.json and DIR/index.html.
Exit 2 for a bad table or argument, 1 for I/O failures.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `fit` sub-command."""
    p = subparsers.add_parser(
        "fit", help="fit the models to a measurement table (CSV, CUReT)", description=__doc__
    )
    p.add_argument("table", type=Path, help="CSV file or CUReT abrdf.dat")
    p.add_argument("--format", choices=("csv", "curet"), help="table format (default: from the file name)")
    p.add_argument("--sample", help="CUReT samples: N, N,M, N-M or all")
    p.add_argument("--table", dest="geometry", type=Path, help="CUReT table.txt (default: beside abrdf.dat)")
    p.add_argument(
        "--models", help="comma-separated model names (default: lambert,oren-nayar,vh-rough,corrected-bk)"
    )
    p.add_argument(
        "--error-model",
        choices=("misfit", "given", "auto"),
        default="misfit",
        help="misfit (default): estimate rel and abs misfit terms; given: the stderr column alone; "
        "auto: the stderr column where a model passes the chi^2 test at p >= 1e-3, misfit where not",
    )
    p.add_argument("--out", type=Path, help="output folder (default ./NAME-fit)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="dask.distributed scheduler for several samples")
    p.add_argument("--workers", type=int, help="local worker processes for several samples (default: cores)")
    p.add_argument("--no-html", action="store_true", help="write report.json only")
    p.set_defaults(run=run)


def table_format(path: Path, given: str | None) -> str:
    """The table format: given, else csv for *.csv and curet for *.dat; ValueError otherwise."""
    if given:
        return given
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return "csv"
    if suffix == ".dat":
        return "curet"
    raise ValueError(f"{path}: cannot tell the format from the name: give --format csv or --format curet")


def read_tables(path: Path, fmt: str, sample: str | None, geometry: Path | None) -> list[Any]:
    """The tables of TABLE (one for csv, one per sample for curet)."""
    from analysis.tables import read_csv_table, read_curet

    if not path.exists():
        raise ValueError(f"{path}: no such file")
    if fmt == "csv":
        if sample is not None or geometry is not None:
            raise ValueError("--sample and --table apply to --format curet only")
        return [read_csv_table(path)]
    if sample is None:
        raise ValueError(f"{path}: CUReT holds 61 samples: choose with --sample N, N,M, N-M or all")
    return read_curet(path, sample, table=geometry)


def run(args: argparse.Namespace) -> int:
    """Fit TABLE and print the best model per sample and the report paths."""
    from analysis.tables.fit_table import DEFAULT_MODELS, check_models, fit_table
    from analysis.tables.report_page import render_table_html, write_files

    fmt = table_format(args.table, args.format)
    models = check_models(args.models.split(",")) if args.models is not None else list(DEFAULT_MODELS)
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers {args.workers}: must be >= 1")
    tables = read_tables(args.table, fmt, args.sample, args.geometry)
    stem = args.table.stem if fmt == "csv" else "curet"
    out = args.out if args.out is not None else Path.cwd() / f"{stem}-fit"
    if len(tables) == 1 and args.scheduler is None:
        result = fit_table(tables[0], models, error_model=args.error_model)
        _, html_path = write_files(out, result.data, None if args.no_html else render_table_html(result.data))
        print(_line(result.data))
        print(f"report: {html_path or out / 'report.json'}")
        return 0
    from gonio.batch import fit_tables

    rows = fit_tables(
        tables, out, models, args.error_model, args.scheduler, args.workers, page=not args.no_html
    )
    for r in rows:
        print(f"sample {r['sample']} {r['name']}: best (AIC) {r['best_model']}, (BIC) {r['best_model_bic']}")
    print(f"summary: {out / 'summary.json'}")
    print(f"index: {out / 'index.html'}")
    return 0


def _line(data: dict[str, Any]) -> str:
    best = data.get("best_model")
    if best is None:
        return "no model could be fitted"
    f = data["fits"][best]
    text = f"best model (AIC): {best}; relative RMS misfit {100 * (f.get('relative_rms') or 0):.3g} %"
    p = (f.get("params") or {}).get("slope")
    if p is not None:
        ci = f" (95 % CI {p['ci95'][0]:.4g} .. {p['ci95'][1]:.4g})" if p.get("ci95") else " (no interval)"
        text += f"; slope m = {p['value']:.4g}{ci}"
    return text + f"; best (BIC): {data.get('best_model_bic')}"
