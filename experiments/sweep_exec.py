"""Running a sweep on Dask: runs sent in chunks, journaled as they finish, resumable.

- The runs of one design point on one scenario (every controller) form a
  :class:`~torqueshape.experiments.sweep_runs.Unit`: the ideal lash-free truck is computed once
  for them. Units go to the workers in chunks (:func:`chunked`), so that scheduling and
  serialisation cost little against runs of 0.05–1 s each.
- Each finished chunk's rows are written to ``OUT/journal/`` at once, as one JSON-lines file,
  atomically. The journal's ``manifest.json`` holds the toolkit version and the spec's digest:
  re-running the same spec into the same ``--out`` skips the runs already there, and a journal
  of another version or spec is refused (:class:`JournalError`), before any work.
- A worker that dies has its chunk redone by the scheduler on another worker; a chunk that
  kills every worker it is tried on (Dask's ``allowed-failures``) is recorded as failed. A run
  that raises is recorded as failed by the worker itself, with its error, and the sweep goes on.
- The table is sorted by run (stage, point, scenario, controller), so it does not depend on
  worker count or completion order; only ``run_time_s`` measures the machine.

A ``refine`` stage (after a Morris screen) is designed from the screen's rows
(:func:`~torqueshape.experiments.sweep_analysis.screened_factors`), which are themselves
deterministic, so a resumed sweep designs the same refine stage.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from torqueshape.core.atomic import atomic_write_text
from torqueshape.core.outdir import OutputError
from torqueshape.experiments.sweep_design import Point, design_points
from torqueshape.experiments.sweep_runs import (
    Unit,
    evaluate_unit,
    point_scenario,
    run_id,
    run_row,
)
from torqueshape.experiments.sweep_spec import SweepSpec

__all__ = ["JOURNAL", "Journal", "JournalError", "SweepProgress", "SweepResult", "chunked",
           "dask_client", "run_chunk", "run_scenario", "run_sweep", "stage_units"]

JOURNAL = "journal"
#: Chunks per worker the units are split into at least (the balance at the end), and the most
#: units in one chunk of closed-loop runs (a chunk lost with its worker is redone whole); an
#: analytic evaluation (microseconds a run) takes chunks of up to :data:`MAX_CHUNK_ANALYTIC`.
CHUNKS_PER_WORKER = 8
MAX_CHUNK = 8
MAX_CHUNK_ANALYTIC = 4096


class JournalError(OutputError):
    """A journal in ``--out`` that this sweep cannot resume: another version or spec."""


@dataclass(frozen=True)
class SweepResult:
    """Every row (sorted by run), how many runs this call ran and how many it found done in
    the journal, the failures among all rows, the wall time, and the stages' factors."""

    rows: list[dict[str, Any]]
    ran: int
    resumed: int
    failed: int
    elapsed_s: float
    stages: dict[str, dict[str, Any]]


class Journal:
    """``OUT/journal``: the rows of finished chunks, and whose they are."""

    def __init__(self, out: Path, spec: SweepSpec, version: str) -> None:
        self.folder = Path(out) / JOURNAL
        manifest = {"toolkit": version, "spec": spec.name, "digest": spec.digest}
        path = self.folder / "manifest.json"
        if path.is_file():
            found = json.loads(path.read_text())
            for key, what in (("toolkit", "toolkit version"), ("digest", "spec")):
                if found.get(key) != manifest[key]:
                    raise JournalError(
                        f"{self.folder}: a journal of another {what} ({found.get(key)!r}, "
                        f"this is {manifest[key]!r}): resume it with that one, or sweep into "
                        "another --out")
        self._manifest = manifest

    def done(self) -> dict[str, dict[str, Any]]:
        """Rows already journaled, by run id."""
        rows: dict[str, dict[str, Any]] = {}
        for f in sorted(self.folder.glob("chunk-*.jsonl")):
            for line in f.read_text().splitlines():
                row = json.loads(line)
                rows[row["run_id"]] = row
        return rows

    def record(self, rows: list[dict[str, Any]]) -> None:
        """One finished chunk's rows, as one file written atomically."""
        if not (self.folder / "manifest.json").is_file():
            atomic_write_text(self.folder / "manifest.json",
                              json.dumps(self._manifest, indent=2) + "\n")
        tag = hashlib.sha256("\n".join(r["run_id"] for r in rows).encode()).hexdigest()[:16]
        atomic_write_text(self.folder / f"chunk-{tag}.jsonl",
                          "".join(json.dumps(r, default=_plain) + "\n" for r in rows))


def _plain(value: Any) -> Any:
    if hasattr(value, "item"):  # NumPy scalars
        return value.item()
    raise TypeError(f"{type(value).__name__} is not a table value")


class SweepProgress:
    """Runs done and failed, the rate and the time left, one line on stderr per chunk."""

    def __init__(self, total: int, done: int, name: str, stream=None) -> None:
        self.total, self.done, self.failed, self.name = total, done, 0, name
        self.start, self.first = time.monotonic(), done
        self.stream = stream or sys.stderr

    def __call__(self, rows: list[dict[str, Any]]) -> None:
        self.done += len(rows)
        self.failed += sum(bool(r.get("failed")) for r in rows)
        elapsed = time.monotonic() - self.start
        rate = (self.done - self.first) / elapsed if elapsed > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else math.inf
        eta = f"{int(left // 60)}:{int(left % 60):02d}" if math.isfinite(left) else "?"
        self.stream.write(f"sweep {self.name}: {self.done}/{self.total} runs, {self.failed} "
                          f"failed, {rate:.2f} runs/s, {eta} left\n")
        self.stream.flush()


def stage_units(spec: SweepSpec, points: list[Point], version: str) -> list[Unit]:
    """Every (point, scenario) of a stage as a unit of work, in run order."""
    sample = None
    if spec.design.method == "draws" and points and points[0].stage == "main":
        from torqueshape.experiments.draws import draws

        sample = draws(spec.design.samples, spec.seed)
    scenarios = spec.scenarios or (None,)
    return [Unit(p.stage, p.index, j, s, p.values, spec.controllers, spec.factors, spec.sensors,
                 spec.seed, spec.evaluate, sample[p.draw] if sample is not None else None,
                 version)
            for p in points for j, s in enumerate(scenarios)]


def chunked(units: list[Unit], workers: int, most: int = MAX_CHUNK) -> list[list[Unit]]:
    """``units`` in consecutive chunks: at least :data:`CHUNKS_PER_WORKER` per worker, at
    most ``most`` units each."""
    size = max(1, min(most, math.ceil(len(units) / (CHUNKS_PER_WORKER * max(1, workers)))))
    return [units[i:i + size] for i in range(0, len(units), size)]


def run_chunk(units: list[Unit], evaluator: Callable[[Unit], list[dict]] = evaluate_unit,
              ) -> list[dict[str, Any]]:
    """The rows of every unit of a chunk (on a worker)."""
    return [row for u in units for row in evaluator(u)]


def _lost(chunk: list[Unit], exc: BaseException) -> list[dict[str, Any]]:
    """A chunk the cluster could not run (every worker it went to died): failed rows."""
    return [run_row(u, c) | {"failed": True, "error": f"{type(exc).__name__}: {exc}",
                             "run_time_s": math.nan}
            for u in chunk for c in u.controllers]


def _finished(pending: set, timeout: float = 0.5) -> tuple[set, set]:
    """(done, still pending), waited for in slices: a Ctrl-C handed to another thread than
    the main one is raised within one slice, not at the next chunk's end."""
    from distributed import wait

    try:
        done, rest = wait(pending, timeout=timeout, return_when="FIRST_COMPLETED")
    except TimeoutError:
        return set(), pending
    return set(done), set(rest)


def _run_units(client, units: list[Unit], journal: Journal, evaluator, progress) -> None:
    workers = max(1, len(client.scheduler_info().get("workers", {})))
    analytic = units and units[0].evaluate != "closed-loop"
    chunks = chunked(units, workers, MAX_CHUNK_ANALYTIC if analytic else MAX_CHUNK)
    futures = {client.submit(run_chunk, c, evaluator, pure=False): c for c in chunks}
    pending = set(futures)
    while pending:
        done, pending = _finished(pending)
        for future in done:
            try:
                rows = future.result()
            except Exception as exc:  # the chunk killed its workers: recorded, it goes on
                rows = _lost(futures[future], exc)
            journal.record(rows)
            progress(rows)


def _stage(client, spec: SweepSpec, points: list[Point], journal: Journal, version: str,
           evaluator, progress_factory) -> tuple[list[dict], int, int]:
    units = stage_units(spec, points, version)
    done = journal.done()
    todo = [u for u in units
            if any(run_id(u.stage, u.point, u.scenario_index, c) not in done
                   for c in u.controllers)]
    total = sum(len(u.controllers) for u in units)
    progress = progress_factory(total, total - sum(len(u.controllers) for u in todo))
    if todo:
        _run_units(client, todo, journal, evaluator, progress)
    done = journal.done()
    rows = [done[run_id(u.stage, u.point, u.scenario_index, c)] for u in units
            for c in u.controllers]
    return rows, sum(len(u.controllers) for u in todo), total - sum(
        len(u.controllers) for u in todo)


def run_sweep(spec: SweepSpec, out: Path, client, version: str,
              evaluator: Callable[[Unit], list[dict]] = evaluate_unit,
              stream=None) -> SweepResult:
    """Every stage of ``spec`` on ``client``'s cluster, journaled in ``out/journal``."""
    from torqueshape.experiments.sweep_analysis import screened_factors

    start = time.monotonic()
    journal = Journal(out, spec, version)

    def progress_factory(total, done):
        return SweepProgress(total, done, spec.name, stream)

    main = design_points(spec)
    rows, ran, resumed = _stage(client, spec, main, journal, version, evaluator,
                                progress_factory)
    stages = {"main": {"method": spec.design.method, "factors": [f.name for f in
                                                                 spec.continuous]}}
    refine = spec.design.refine
    if refine is not None:
        keep = screened_factors(spec, rows, refine)
        fixed = {f.name: f.nominal for f in spec.continuous if f not in keep}
        points = design_points(spec, "refine", refine.method, refine.samples, keep, fixed)
        more, r2, d2 = _stage(client, spec, points, journal, version, evaluator,
                              progress_factory)
        rows, ran, resumed = rows + more, ran + r2, resumed + d2
        stages["refine"] = {"method": refine.method, "factors": [f.name for f in keep]}
    return SweepResult(rows, ran, resumed, sum(bool(r.get("failed")) for r in rows),
                       time.monotonic() - start, stages)


def run_scenario(spec: SweepSpec, row: dict[str, Any]):
    """The scenario a row ran on (its factors applied), to re-run it alone."""
    draw = None
    if spec.design.method == "draws" and row["stage"] == "main":
        from torqueshape.experiments.draws import draws

        draw = draws(spec.design.samples, spec.seed)[row["draw"]]
    j = int(row["run_id"].split(":")[2])
    values = {f.name: row[f.name] for f in spec.factors if f.name in row}
    unit = Unit(row["stage"], row["point"], j, spec.scenarios[j], values, (), spec.factors,
                spec.sensors, spec.seed)
    s = point_scenario(spec.scenarios[j], spec.factors, values, spec.sensors, unit.sensor_seed,
                       draw)
    return replace(s, name=f"{spec.name}-{row['run_id']}".replace(":", "-"))


@contextlib.contextmanager
def _workers_ignore_sigint() -> Iterator[None]:
    """While local workers start: SIGINT ignored, which their processes inherit, so a Ctrl-C
    at the terminal (sent to the whole process group) stops the sweep here, in this process,
    and not each worker with a traceback of its own; the cluster's close ends them."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A ``dask.distributed`` client: of the cluster at ``scheduler``, or of a local cluster
    of ``workers`` processes (default: one per core), one thread each."""
    from distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler) as client:
            yield client
        return
    n = workers or os.cpu_count() or 1
    with _workers_ignore_sigint():
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=logging.ERROR)
    with cluster, Client(cluster) as client:
        yield client
