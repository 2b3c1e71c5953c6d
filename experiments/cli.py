"""The ``torqueshape`` command line (its contract: ``docs/cli.md``).

- Bad input (an unknown option, an invalid parameter, scenario or file, an operating point the
  plant cannot hold, an ``--out`` that cannot be written) prints one ``error: ...`` line
  naming the field or the file and exits with code 2, without a traceback and before any
  work, writing nothing. ``--check`` validates every input the same way and stops there.
- A command writes into a staging folder inside ``--out`` (:mod:`torqueshape.core.outdir`);
  its files move into place when it completes (exit 0, or 1 when a run inside it failed and
  is reported in its outputs). An interrupt exits with 130 and leaves nothing staged; a
  closed stdout (``| head``) ends the command quietly (141, as for SIGPIPE).

Each command imports what it runs when it runs, so ``--help`` and a bad option answer before
CasADi and matplotlib load.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path

from torqueshape.core.errors import OperatingPointError, ParameterError
from torqueshape.core.units import REFERENCE_ENGINE_SPEED_RPM, rad_to_deg, rpm_to_rad_s
from torqueshape.plant.parameters import DrivelineParams

__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_CLOSED_PIPE",
    "EXIT_INTERRUPTED",
    "build_parser",
    "cmd_compare",
    "cmd_limits",
    "cmd_monte_carlo",
    "cmd_mpc_codegen",
    "cmd_params",
    "cmd_pid_design",
    "cmd_reduce",
    "cmd_reproduce",
    "cmd_simulate",
    "main",
]

EXIT_RUN_FAILED = 1  # a run failed inside a multi-run command; the others completed
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT
EXIT_CLOSED_PIPE = 141  # 128 + SIGPIPE


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2, like every other bad input
        self.exit(EXIT_BAD_INPUT, f"error: {message}\n(see '{self.prog} --help')\n")


def _parse_overrides(items: Sequence[str]) -> dict[str, object]:
    out: dict[str, object] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ParameterError("--set", item, "group.field=value")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            raise ParameterError(key.strip(), raw,
                                 "a TOML value (number, true/false, list)") from None
        out[key.strip()] = value
    return out


def _load_params(args: argparse.Namespace) -> DrivelineParams:
    path = getattr(args, "params", None)
    params = DrivelineParams.load(path) if path else DrivelineParams()
    return params.with_overrides(_parse_overrides(getattr(args, "set", None) or []))


def _controller_settings(args: argparse.Namespace) -> dict:
    """The ``--controller-settings`` file's tables, by controller name (empty: defaults)."""
    from torqueshape.controllers import registry

    path = getattr(args, "controller_settings", None)
    return registry.load_settings(path) if path else {}


def _run_options(args: argparse.Namespace, scenarios: list) -> list:
    """The scenarios with ``--sensors`` (default: each scenario's ``[sensors]``, else the
    production sensors) and ``--controller-model`` applied."""
    from dataclasses import replace

    from torqueshape.experiments.scenario import sensors_setting
    from torqueshape.plant.sensors import SensorSettings

    if args.sensors:
        chosen = sensors_setting(args.sensors)
        scenarios = [replace(s, sensors=chosen) for s in scenarios]
    else:
        scenarios = [s if s.sensors is not None else replace(s, sensors=SensorSettings.production())
                     for s in scenarios]
    if getattr(args, "controller_model", None):
        model = DrivelineParams.load(args.controller_model)
        scenarios = [s.with_controller_model(model) for s in scenarios]
    for s in scenarios:
        _warn_clipped_request(s)
    return scenarios


def _warn_clipped_request(scenario) -> None:
    """A request above the full-load curve's top is clipped by the engine, as on the truck;
    say so on stderr (docs/cli.md). One below the motoring torque is a lifted pedal (the
    seed's coast requests): the engine motors, and that needs no warning."""
    top = max(scenario.params().engine.full_load_torque)
    asked = max(r for _, r in scenario.request_points)
    if asked > top:
        print(f"warning: {scenario.source or scenario.name}: request.points reach {asked:g} "
              f"N·m, above the engine's full load ({top:g} N·m): the engine delivers at most "
              "that", file=sys.stderr)


def cmd_params(args: argparse.Namespace) -> int:
    params = _load_params(args)
    if args.check:
        return _checked()
    if args.save:
        params.save(args.save)
        print(f"wrote {args.save}")
        return 0
    rows = params.table()
    width = max(len(r[0]) for r in rows)
    print(f"{'parameter':<{width}}  {'value':>14}  description")
    for name, value, doc in rows:
        shown = ", ".join(f"{v:g}" for v in value) if isinstance(value, tuple) else (
            str(value).lower() if isinstance(value, bool) else f"{value:g}")
        print(f"{name:<{width}}  {shown:>14}  {doc}")
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from torqueshape.experiments.open_loop import simulate_scenario
    from torqueshape.experiments.plots import save_figure, three_panel
    from torqueshape.experiments.scenario import load_scenario, scenario_by_name
    from torqueshape.plant.simulate import SimulationSettings

    scenario = (load_scenario(args.scenario) if args.scenario
                else scenario_by_name("tip-in-traversal-500"))
    (scenario,) = _run_options(args, [scenario])
    settings = SimulationSettings(step=args.step) if args.step else None
    base = _load_params(args)
    if args.controller:
        from torqueshape.controllers import registry
        from torqueshape.experiments.closed_loop import HarnessSettings, run_closed_loop

        ctrl = registry.make(args.controller, _controller_settings(args))
        scenario = scenario.with_parameters(base)
        if args.check:
            return _checked()
        trace = run_closed_loop(scenario, ctrl, HarnessSettings(
            simulation=settings or SimulationSettings(), realtime=args.realtime)).trace
    elif args.check:
        return _checked()
    else:
        trace = simulate_scenario(scenario, settings, base_params=base)
    out = Path(args.out)
    # everything is computed before the first file is written
    fig = three_panel(trace, scenario.name)
    trace.to_csv(out / "trace.csv")
    trace.events_to_csv(out / "events.csv")
    save_figure(fig, out / "figure.png")
    n_close = len(trace.closures())
    print(f"{scenario.name}: {trace.time[-1]:.2f} s simulated, {len(trace.events)} backlash "
          f"events ({n_close} closures); wrote {_shown(args)}/trace.csv, events.csv, figure.png")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from torqueshape.experiments.reproduce import run_all, write_outputs

    if args.check:
        return _checked()
    runs, claims, extra = run_all(progress=lambda msg: print(msg, flush=True))
    out = Path(args.out)
    write_outputs(out, runs, claims, extra, args.command_line)
    for c in claims:
        print(f"claim {c.number}: {'PASS' if c.passed else 'FAIL'} — {c.measured}")
    n_pass = sum(c.passed for c in claims)
    print(f"{n_pass}/{len(claims)} claims hold; wrote {_shown(args)}/report.md")
    return 0 if n_pass == len(claims) else 1


def cmd_reduce(args: argparse.Namespace) -> int:
    from torqueshape.core.jit import c_compiler
    from torqueshape.reduced.discretize import discretize
    from torqueshape.reduced.export import export_all
    from torqueshape.reduced.linearize import linearize_plant
    from torqueshape.reduced.report import write_report
    from torqueshape.reduced.two_inertia import build_reduced

    params = _load_params(args)
    speed = rpm_to_rad_s(args.engine_speed_rpm)
    # the operating point must exist: the full linearization there is the reference
    full = linearize_plant(params, args.gear, speed, args.torque, contact=args.contact)
    if args.check:
        return _checked()
    model = build_reduced(params, args.gear, speed)
    dpwa = discretize(model, args.sample_time)
    out = Path(args.out)
    ok = True
    if args.report:
        ok = write_report(params, args.gear, out, args.command_line)
    fmu = not args.no_fmu
    if fmu and c_compiler() is None:  # gcc is optional (README): the FMU is built with it
        print("warning: no C compiler (gcc or cc on PATH): reduced.fmu not built",
              file=sys.stderr)
        fmu = False
    written = export_all(model, dpwa, out, full.operating_point.as_dict(), fmu=fmu)
    L = model.lumped
    print(f"gear {args.gear}: J1 = {L.inertia_engine:.4f} kg·m², J2 = {L.inertia_wheel:.3f} "
          f"kg·m², k = {L.stiffness:.1f} N·m/rad, c = {L.damping:.3f} N·m·s/rad, "
          f"half gap = {rad_to_deg(L.half_gap):.2f}°, shuffle {L.shuffle_frequency_hz:.2f} Hz;"
          f" Ts = {dpwa.sample_time} s, {dpwa.delay_steps} delay states")
    print(f"wrote {len(written)} files to {_shown(args)}"
          + (" and report.md" if args.report else ""))
    return 0 if ok else 1


def cmd_mpc_codegen(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from torqueshape.controllers.monitor import MonitorSettings
    from torqueshape.controllers.mpc import MpcSettings
    from torqueshape.controllers.mpc_codegen import generate
    from torqueshape.core.settings import read_toml

    params = _load_params(args)
    settings = _controller_settings(args).get("mpc") or MpcSettings()
    if args.horizon is not None:
        settings = replace(settings, horizon=args.horizon)
    if not 0.001 <= args.sample_time <= 0.1:
        raise ParameterError("--sample-time", args.sample_time, "0.001 … 0.1 s")
    monitor = MonitorSettings()
    if args.monitor:  # a [monitor] table, or its fields at the top level
        data = read_toml(args.monitor)
        table = data["monitor"] if "monitor" in data else data
        if not isinstance(table, dict):
            raise ParameterError(f"{args.monitor}: [monitor]", table, "a table of the "
                                 "monitor's fields")
        monitor = MonitorSettings.from_dict(table)
    monitor.window(args.sample_time)
    if not 10 <= args.max_iterations <= 100000:
        raise ParameterError("--max-iterations", args.max_iterations, "10 … 100000")
    if args.check:
        return _checked()
    written = generate(Path(args.out), settings=settings, params=params, monitor=monitor,
                       sample_time=args.sample_time, max_iterations=args.max_iterations,
                       expand=args.expand)
    print(f"one MPC module for every gear (N = {settings.horizon}, DAQP from source, at most "
          f"{args.max_iterations} iterations): wrote {len(written)} files to {_shown(args)}; "
          f"build there with make (README.md, ts_mpc.json)")
    return 0


def _controller_names(text: str) -> list[str]:
    """``--controllers``: one or more comma-separated names, each once."""
    names = [c.strip() for c in text.split(",")]
    if not text.strip() or any(not n for n in names):
        raise ParameterError("--controllers", text, "one or more comma-separated names")
    if len(set(names)) < len(names):
        raise ParameterError("--controllers", text, "each name once")
    return names


def _distinct_names(scenarios: list) -> None:
    """Two scenarios of one name would give indistinguishable rows and one overlay."""
    seen: dict[str, str] = {}
    for s in scenarios:
        if s.name in seen:
            raise ParameterError("scenario name", s.name,
                                 f"a name of its own (also {seen[s.name] or 'a shipped one'})")
        seen[s.name] = s.source


def cmd_compare(args: argparse.Namespace) -> int:
    from torqueshape.controllers import registry
    from torqueshape.experiments.closed_loop import HarnessSettings
    from torqueshape.experiments.compare import default_scenarios, run_comparison, write_outputs
    from torqueshape.experiments.scenario import load_scenario

    names = (_controller_names(args.controllers) if args.controllers is not None
             else registry.default_names())
    controller_settings = _controller_settings(args)
    for n in names:
        registry.make(n, controller_settings)  # unknown names fail here, before anything runs
    scenarios = [load_scenario(p) for p in args.scenarios] if args.scenarios else (
        default_scenarios())
    _distinct_names(scenarios)
    scenarios = _run_options(args, scenarios)
    settings = HarnessSettings(period=args.period, realtime=args.realtime)
    if args.check:
        return _checked()
    results, rows, tuning_rows, failures = run_comparison(
        scenarios, names, tuning=args.tuning, settings=settings,
        controller_settings=controller_settings)
    frontiers = {}
    if args.frontier:
        from torqueshape.experiments.frontier import add_frontier_gaps

        frontiers = add_frontier_gaps(rows, scenarios,
                                      progress=lambda msg: print(msg, file=sys.stderr, flush=True))
    out = Path(args.out)
    write_outputs(out, results, rows, tuning_rows, args.command_line, failures, frontiers)
    for r in rows:
        m = r.metrics
        stalled = "  STALLED" if m.get("stalled", 0.0) > 0 else ""
        print(f"{r.scenario:24s} {r.controller:10s} clunk {m['clunk_rad_s']:6.2f} rad/s  "
              f"jerk {m['jerk_peak_lp_m_s3']:6.1f} m/s³  "
              f"shuffle {m['shuffle_dev_p2p_m_s2']:5.2f} m/s²  "
              f"loss {m['response_loss_s']:.3f} s  fallbacks {int(m['fallbacks'])}{stalled}"
              + (f"  frontier gap {m['frontier_gap_s']:.3f} s" if "frontier_gap_s" in m else ""))
    print(f"wrote {_shown(args)}/summary.md, metrics.csv, metrics.json, overlays and "
          "pareto.png")
    for f in failures:
        print(f"error: {f.scenario} × {f.controller} failed: {f.error}", file=sys.stderr)
    return EXIT_RUN_FAILED if failures else 0


def cmd_limits(args: argparse.Namespace) -> int:
    import json

    from torqueshape.core.atomic import atomic_write_text
    from torqueshape.experiments.compare import failures_markdown
    from torqueshape.experiments.frontier import check_frontier_scenario
    from torqueshape.experiments.limits import limits_figure, limits_markdown, scenario_limits
    from torqueshape.experiments.plots import save_figure
    from torqueshape.experiments.scenario import load_scenario, scenario_by_name

    scenarios = [load_scenario(p) for p in args.scenarios] if args.scenarios else [
        scenario_by_name(n) for n in ("tip-in-traversal-500", "tip-out-traversal-150")]
    scenarios = _run_options(args, scenarios)
    for s in scenarios:
        check_frontier_scenario(s)  # before anything runs
    if args.check:
        return _checked()
    items, failures = [], []
    for s in scenarios:  # one scenario that fails must not lose the others: exit 1
        try:
            items.append(scenario_limits(s, progress=lambda msg: print(msg, flush=True)))
        except Exception as exc:
            failures.append((s.name, f"{type(exc).__name__}: {exc}"))
    text = limits_markdown(items, args.command_line)
    if failures:
        text += "\n" + "\n".join(failures_markdown("Failed scenarios", ("scenario", "error"),
                                                   failures))
    data = json.dumps([i.as_dict() for i in items], indent=2,
                      default=lambda v: None if isinstance(v, float) and v != v else float(v))
    fig = limits_figure(items) if items else None
    out = Path(args.out)
    atomic_write_text(out / "limits.md", text)
    atomic_write_text(out / "limits.json", data)
    if fig is not None:
        save_figure(fig, out / "limits.png")
    print(text)
    print(f"wrote {_shown(args)}/limits.md, limits.json" + (" and limits.png" if items else ""))
    for name, why in failures:
        print(f"error: {name} failed: {why}", file=sys.stderr)
    return EXIT_RUN_FAILED if failures else 0


def cmd_monte_carlo(args: argparse.Namespace) -> int:
    import json

    from torqueshape.controllers import registry
    from torqueshape.core.atomic import atomic_write_text
    from torqueshape.core.provenance import provenance
    from torqueshape.experiments.compare import Progress
    from torqueshape.experiments.draws import draws
    from torqueshape.experiments.monte_carlo import (
        monte_carlo,
        monte_carlo_figure,
        monte_carlo_markdown,
        rows_csv,
        summarize,
    )
    from torqueshape.experiments.plots import save_figure
    from torqueshape.experiments.scenario import load_scenario, scenario_by_name

    scenario = load_scenario(args.scenario) if args.scenario else scenario_by_name(
        "tip-in-traversal-500")
    names = tuple(_controller_names(args.controllers))
    for name in names:
        registry.make(name)  # a bad name fails before any run
    draws(args.draws, args.seed)  # and a bad count or seed
    if args.check:
        return _checked()
    progress = Progress(args.draws)
    failures: list[dict] = []
    rows = monte_carlo(scenario, names, args.draws, args.seed, progress, failures)
    summary = summarize(rows)
    text = monte_carlo_markdown(scenario.name, summary, args.draws, args.seed,
                                provenance(args.command_line), failures)
    doc = {"scenario": scenario.name, "draws": args.draws, "seed": args.seed,
           "controllers": summary}
    if failures:
        doc["failures"] = failures
    out = Path(args.out)
    atomic_write_text(out / "draws.csv", rows_csv(rows))
    atomic_write_text(out / "summary.json", json.dumps(doc, indent=2) + "\n")
    atomic_write_text(out / "summary.md", text)
    save_figure(monte_carlo_figure(rows), out / "monte-carlo.png")
    print(text)
    print(f"wrote {_shown(args)}/summary.md, summary.json, draws.csv and monte-carlo.png")
    for f in failures:
        print(f"error: draw {f['draw']} × {f['controller']} failed: {f['error']}",
              file=sys.stderr)
    return EXIT_RUN_FAILED if failures else 0


def cmd_pid_design(args: argparse.Namespace) -> int:
    from torqueshape.controllers.pid_design import design_gains
    from torqueshape.plant.parameters import validate_gear

    params = _load_params(args)
    gears = range(1, 11) if args.gear == "all" else [validate_gear(args.gear)]
    if args.check:
        return _checked()
    print("gear  Kp [N·m·s/rad]  Kd [N·m·s²/rad]  GM [dB]  PM [deg]  ζ open  ζ closed  shuffle")
    for g in gears:
        d = design_gains(params, g, args.sample_time)
        print(f"{g!s:>4}  {d.kp:14.3f}  {d.kd:15.4f}  {d.gain_margin_db:7.1f}  "
              f"{d.phase_margin_deg:8.1f}  {d.damping_open_loop:6.3f}  {d.damping_closed_loop:8.3f}"
              f"  {d.shuffle_hz:5.2f} Hz")
    return 0


def _realtime(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--realtime", action="store_true",
                    help="hold each controller step to the harness's wall-clock budget (a "
                         "step over it gets the safe fallback): results then depend on the "
                         "machine's load; off, two identical runs give identical outputs")


def _common(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--params", metavar="FILE.toml", help="parameter file (default: F-150)")
    sp.add_argument("--set", action="append", metavar="GROUP.FIELD=VALUE",
                    help="override one parameter (repeatable)")


def _controller_settings_option(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--controller-settings", metavar="FILE.toml",
                    help="controller settings, one table per controller ([pid], [mpc], "
                         "...); the rest keep their defaults")


def _controller_model_option(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--controller-model", metavar="FILE.toml",
                    help="the controllers' own parameter set (default: the F-150 with each "
                         "scenario's [controller.parameters]); --params and a scenario's "
                         "[parameters] change the truck only")


def _sensors_option(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--sensors", metavar="ideal|production|FILE.toml",
                    help="what the controllers read (default: each scenario's [sensors], "
                         "else production): exact signals, the production sensor models "
                         "(docs/estimation.md), or a file of sensor settings; reference rows "
                         "(mpc-oracle, pid-oracle) read exact signals whatever this says")


def _out(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--out", required=True, metavar="DIR", help="output folder")


def _add_run_commands(sub) -> None:
    """params, simulate, compare, reproduce."""
    sp = sub.add_parser("params", help="print the plant parameter table")
    _common(sp)
    sp.add_argument("--save", metavar="FILE.toml", help="write the parameters to TOML instead")
    sp.set_defaults(func=cmd_params)

    sp = sub.add_parser("simulate", help="simulate a scenario open loop")
    sp.add_argument("scenario", nargs="?", help="scenario TOML (default: seed 3.1.2.2 tip-in)")
    _out(sp)
    sp.add_argument("--step", type=float, help="RK4 sub-step [s] (default 5e-4)")
    sp.add_argument("--controller", help="run closed loop with this controller")
    _realtime(sp)
    _sensors_option(sp)
    _controller_model_option(sp)
    _controller_settings_option(sp)
    _common(sp)
    sp.set_defaults(func=cmd_simulate)

    sp = sub.add_parser("compare", help="every controller on every scenario, closed loop")
    sp.add_argument("scenarios", nargs="*", help="scenario TOML files (default: seed traversals)")
    sp.add_argument("--controllers", help="comma-separated names (default: every registered "
                                          "controller but mpc-c, which builds C)")
    _out(sp)
    sp.add_argument("--tuning", action="store_true",
                    help="also run each tunable controller at its tuning levels (tuning.csv, "
                         "pareto.png)")
    sp.add_argument("--period", type=float, default=0.01, help="controller period [s]")
    _realtime(sp)
    _sensors_option(sp)
    _controller_model_option(sp)
    sp.add_argument("--frontier", action="store_true",
                    help="also trace each scenario's physical frontier and add frontier_gap_s "
                         "to every row (minutes per scenario; frontier.json, pareto.png)")
    _controller_settings_option(sp)
    sp.set_defaults(func=cmd_compare)

    sp = sub.add_parser("reproduce", help="run the seed's seven scenarios and check its claims")
    _out(sp)
    sp.set_defaults(func=cmd_reproduce)


def _add_design_commands(sub) -> None:
    """limits, pid-design, reduce, mpc-codegen."""
    sp = sub.add_parser("limits", help="the physical frontier of tip-ins and tip-outs, and "
                                       "each controller's gap to it")
    sp.add_argument("scenarios", nargs="*",
                    help="scenario TOML files, each a request that changes once (default: the "
                         "seed's 500 N·m/s traversal tip-in and its tip-out)")
    _out(sp)
    _sensors_option(sp)
    sp.set_defaults(func=cmd_limits)

    sp = sub.add_parser("monte-carlo", help="controllers on seeded draws of trucks and sensors, "
                                            "each paired with none on the same truck")
    sp.add_argument("scenario", nargs="?",
                    help="scenario TOML (default: the seed's 500 N·m/s traversal tip-in)")
    sp.add_argument("--draws", type=int, default=200, help="how many trucks (default 200)")
    sp.add_argument("--seed", type=int, default=2026, help="the draws' seed (default 2026)")
    sp.add_argument("--controllers", default="pid,mpc",
                    help="comma-separated names, paired with none (default: pid,mpc)")
    _out(sp)
    sp.set_defaults(func=cmd_monte_carlo)

    sp = sub.add_parser("pid-design", help="active-damping gains and margins per gear")
    sp.add_argument("--gear", default="all", help="gear 1..10, R, or all (default)")
    sp.add_argument("--sample-time", type=float, default=0.01, help="controller period [s]")
    _common(sp)
    sp.set_defaults(func=cmd_pid_design)

    sp = sub.add_parser("reduce", help="derive, validate and export the reduced model")
    sp.add_argument("--gear", default="5", help="gear 1..10 or R (default 5)")
    sp.add_argument("--engine-speed-rpm", type=float, default=REFERENCE_ENGINE_SPEED_RPM,
                    help="operating point engine speed [rpm] (default: "
                    f"{REFERENCE_ENGINE_SPEED_RPM:g}, the seed's cruise point)")
    sp.add_argument("--torque", type=float, default=None,
                    help="delivered torque at the point [N·m] (default: cruise)")
    sp.add_argument("--contact", default="positive", help="positive or negative")
    sp.add_argument("--sample-time", type=float, default=0.01, help="ZOH sample time [s]")
    _out(sp)
    sp.add_argument("--report", action="store_true", help="also write the validation report")
    sp.add_argument("--no-fmu", action="store_true", help="skip the FMU")
    _common(sp)
    sp.set_defaults(func=cmd_reduce)

    sp = sub.add_parser("mpc-codegen", help="the MPC step as one C module for every gear")
    _out(sp)
    sp.add_argument("--horizon", type=int, default=None,
                    help="horizon [steps] (default: the [mpc] settings', 30)")
    sp.add_argument("--sample-time", type=float, default=0.01, help="controller period [s]")
    sp.add_argument("--max-iterations", type=int, default=200,
                    help="the QP solver's iteration cap (default 200)")
    sp.add_argument("--monitor", metavar="FILE.toml",
                    help="the torque monitor's envelope ([monitor]; default: its defaults)")
    sp.add_argument("--expand", action="store_true",
                    help="the QP data as one flat expression graph: a far smaller state struct, "
                         "a far longer C file and build")
    _controller_settings_option(sp)
    _common(sp)
    sp.set_defaults(func=cmd_mpc_codegen)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="torqueshape", description="Model-predictive torque shaping of drivelines.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_run_commands(sub)
    _add_design_commands(sub)
    from torqueshape.experiments.sweep_cli import add_sweep_commands

    add_sweep_commands(sub, _out)
    for sp in sub.choices.values():
        sp.add_argument("--check", action="store_true",
                        help="validate every input (and --out), run nothing, write nothing; "
                             "exit 0 or 2")
    return p


def _checked() -> int:
    """``--check``: every input valid; nothing run or written."""
    print("check: the inputs are valid; nothing was run or written")
    return 0


def _shown(args: argparse.Namespace) -> Path:
    """The output folder as the user named it (``args.out`` is its staging folder)."""
    return Path(getattr(args, "out_shown", args.out))


def _run(func: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """``func(args)``, its outputs staged inside ``--out`` (checked first) and moved into
    place when it returns; ``--check``: the output folder checked, nothing run or written
    past the command's own validation."""
    from torqueshape.core.outdir import check_out, staged

    out = getattr(args, "out", None)
    if out is None:
        return func(args)
    final = check_out(out)
    args.out_shown = str(final)
    if getattr(args, "check", False):
        return func(args)
    with staged(final) as stage:
        args.out = str(stage)
        return func(args)


def _quiet_stdout() -> None:
    """After the reader closed stdout: send the rest to /dev/null, so the interpreter's own
    flush at exit does not raise again."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())


def main(argv: Sequence[str] | None = None) -> int:
    from torqueshape.core.outdir import OutputError
    from torqueshape.experiments.scenario import ScenarioError
    from torqueshape.experiments.sweep_spec import SweepSpecError

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "sweep-report" and args.out is None:
        args.out = args.folder  # the report goes beside the table it analyses
    args.command_line = "torqueshape " + shlex.join(sys.argv[1:] if argv is None else argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return _run(func, args)
    except (ParameterError, ScenarioError, SweepSpecError, OperatingPointError, OutputError,
            FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted: nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        _quiet_stdout()
        return EXIT_CLOSED_PIPE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
