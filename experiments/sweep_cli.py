"""``torqueshape sweep`` and ``torqueshape sweep-report`` (the contract: ``docs/cli.md``).

``sweep`` validates the spec and the journal in ``--out`` before any work, runs on a local Dask
cluster (``--workers``, default one per core) or on ``--scheduler ADDRESS``, journals every
finished chunk in ``--out/journal`` (kept when interrupted, so the same command resumes), and
writes the table and its analysis through the staging folder when every run is done.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from torqueshape.core.errors import ParameterError

__all__ = ["add_sweep_commands", "cmd_sweep", "cmd_sweep_report"]


def _workers(value: int | None) -> int | None:
    if value is not None and not 1 <= value <= 1024:
        raise ParameterError("--workers", value, "an integer in [1, 1024]")
    return value


def _worst_scenarios(spec, rows) -> dict:
    from torqueshape.experiments.sweep_analysis import analysis_metrics
    from torqueshape.experiments.sweep_exec import run_scenario
    from torqueshape.experiments.sweep_report import worst_runs

    if spec.evaluate == "ishigami" or not spec.scenarios:
        return {}
    return {r["run_id"]: run_scenario(spec, r) for _, r in worst_runs(rows,
                                                                       analysis_metrics(spec))}


def cmd_sweep(args: argparse.Namespace) -> int:
    import json

    from torqueshape.core.atomic import atomic_write_text
    from torqueshape.core.provenance import code_version, provenance
    from torqueshape.experiments import cli
    from torqueshape.experiments.sweep_exec import Journal, dask_client, run_sweep
    from torqueshape.experiments.sweep_report import spec_description, write_analysis, write_table
    from torqueshape.experiments.sweep_spec import load_sweep_spec

    spec = load_sweep_spec(args.spec)
    workers = _workers(args.workers)
    final = Path(getattr(args, "out_shown", args.out))
    version = code_version()
    Journal(final, spec, version)  # another version's or spec's journal: refused here
    if args.check:
        return cli._checked()
    with dask_client(args.scheduler, workers) as client:
        result = run_sweep(spec, final, client, version)
    out = Path(args.out)
    info = spec_description(spec, result.stages) | {"elapsed_s": result.elapsed_s}
    write_table(out, result.rows)
    atomic_write_text(out / "sweep.json", json.dumps(info, indent=2) + "\n")
    write_analysis(out, spec, info, result.rows, provenance(args.command_line),
                   _worst_scenarios(spec, result.rows))
    print(f"sweep {spec.name}: {len(result.rows)} runs ({result.ran} run now, "
          f"{result.resumed} from the journal), {result.failed} failed, in "
          f"{result.elapsed_s:.1f} s")
    print(f"wrote {cli._shown(args)}/runs.parquet, runs.csv, sweep.json, summary.md, "
          "sensitivity.csv/json, ecdf.png" + (", sensitivity.png" if any(
              v["method"] in ("morris", "saltelli") for v in result.stages.values()) else ""))
    for r in result.rows:
        if r.get("failed"):
            print(f"error: {r['run_id']} failed: {r.get('error')}", file=sys.stderr)
    return cli.EXIT_RUN_FAILED if result.failed else 0


def cmd_sweep_report(args: argparse.Namespace) -> int:
    from torqueshape.core.provenance import provenance
    from torqueshape.experiments import cli
    from torqueshape.experiments.sweep_report import read_sweep, write_analysis
    from torqueshape.experiments.sweep_spec import SweepSpecError, load_sweep_spec

    folder = Path(args.folder)
    if not (folder / "sweep.json").is_file() or not (folder / "runs.parquet").is_file():
        raise ParameterError("DIR", str(folder), "a folder a sweep wrote (sweep.json and "
                                                 "runs.parquet)")
    spec, info, rows = read_sweep(folder)
    scenarios = {}
    try:  # the worst runs' scenario files need the spec itself, when it is still there
        full = load_sweep_spec(spec.source) if spec.source else None
    except (SweepSpecError, OSError):
        full = None
    if args.check:
        return cli._checked()
    if full is not None and full.digest == spec.digest:
        scenarios = _worst_scenarios(full, rows)
    write_analysis(Path(args.out), spec, info, rows, provenance(args.command_line), scenarios)
    print(f"wrote {cli._shown(args)}/summary.md, sensitivity.csv/json, ecdf.png")
    return 0


def add_sweep_commands(sub, out_option) -> None:
    sp = sub.add_parser("sweep", help="a parameter study or Monte Carlo on Dask, with global "
                                      "sensitivity (docs/scaling.md)")
    sp.add_argument("spec", help="sweep spec TOML (sweeps/*.toml)")
    out_option(sp)
    sp.add_argument("--workers", type=int, default=None,
                    help="local Dask worker processes (default: one per core)")
    sp.add_argument("--scheduler", metavar="ADDRESS", default=None,
                    help="an existing dask.distributed scheduler (tcp://host:8786) instead "
                         "of a local cluster")
    sp.set_defaults(func=cmd_sweep)

    sp = sub.add_parser("sweep-report", help="analyse a finished sweep again: summary.md, "
                                             "ECDFs, sensitivity, the worst runs")
    sp.add_argument("folder", metavar="DIR", help="the sweep's --out")
    sp.add_argument("--out", default=None, metavar="DIR",
                    help="where the report goes (default: DIR itself)")
    sp.set_defaults(func=cmd_sweep_report)
