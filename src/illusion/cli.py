"""The ``illusion`` command line.

Exit codes: 0 success (a run that ends early is a result), 2 bad input with one line
``error: FILE: field.path: what is wrong``, 1 a run that could not be carried out.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from contextlib import contextmanager
from pathlib import Path

from illusion.errors import NumericalError, ScenarioError


def write_run(run, out: Path) -> None:
    """``run.json``, ``trajectory.csv`` and ``trajectory.png`` of INTERFACE.md."""
    from illusion.io import write_csv, write_json
    from illusion.plots import figure_run, save_figure

    write_json(out / "run.json", run.to_json())
    columns = run.trajectory_columns()
    rows = ([k + 1, *row] for k, row in enumerate(zip(*columns.values(), strict=True)))
    write_csv(out / "trajectory.csv", ["stage", *columns], rows)
    save_figure(figure_run(run), out / "trajectory.png")


def _load(path: str, solver: str | None = None):
    """Load a scenario; ``--solver`` replaces ``producer.solver`` (validated like the file)."""
    from illusion.scenario import load_scenario, scenario_from_dict

    scenario = load_scenario(path)
    if solver is not None:
        data = scenario.to_dict()
        data["producer"]["solver"] = solver
        scenario = scenario_from_dict(data, file=f"{path} (--solver)")
    return scenario


@contextmanager
def _stage_progress(name: str, quiet: bool):
    """A progress bar of stages on stderr, shown only for runs that take more than a second."""
    if quiet:
        yield None
        return
    from tqdm import tqdm

    with tqdm(desc=name, unit=" stages", delay=1.0, leave=False, file=sys.stderr) as bar:
        yield lambda k: bar.update(1)


def cmd_run(args: argparse.Namespace) -> int:
    from illusion.simulate import simulate

    scenario = _load(args.scenario, args.solver)
    with _stage_progress(scenario.name, args.quiet) as on_stage:
        try:
            run = simulate(scenario, on_stage=on_stage)
        except ScenarioError as exc:  # raised while building the parts: this file's fault
            raise exc if exc.file else exc.with_file(args.scenario) from None
    write_run(run, Path(args.out))
    if args.animate:
        from illusion.animate import write_animations

        for path in write_animations(run, Path(args.out)):
            print(f"wrote {path}")
    print(repr(run))
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    from illusion.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    kinds = f"{scenario.receiver.model} receiver, {scenario.producer.policy} producer"
    print(f"{args.scenario}: ok ({kinds})")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from illusion.io import write_json
    from illusion.plots import (
        figure_run,
        figure_scene,
        figure_sensor_model,
        save_all,
        sensor_example,
    )
    from illusion.report import reproduce_report, write_report
    from illusion.reproduce import reproduce_runs, summary, table

    out = Path(args.out)
    runs = reproduce_runs()
    for name, run in runs.items():
        write_json(out / f"{name}.run.json", run.to_json())
        save_all(figure_run(run), out / name)  # NAME.png, NAME.svg, NAME.pdf
        save_all(figure_scene(run), out / f"{name}-scene")
    example = sensor_example(next(iter(runs.values()))) if runs else None
    save_all(figure_sensor_model(example), out / "sensor-model")
    write_json(out / "summary.json", summary(runs))
    write_report(out / "report.html", reproduce_report(out))
    print(table(runs))
    print(
        f"\nwrote {out / 'summary.json'}, {out / 'report.html'}, and per run NAME.run.json and "
        f"the figures NAME and NAME-scene (png, svg, pdf) in {out}/"
    )
    return 0


#: Modules that add their own subcommands: each has ``register(subparsers)``.
PLUGIN_COMMANDS = ("illusion.report", "illusion.sweep", "illusion.bench")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="illusion", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="one closed-loop run of a scenario")
    r.add_argument("scenario")
    r.add_argument("--out", required=True, help="folder for run.json, trajectory.csv/png")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument(
        "--solver",
        help="C-OPT solver of an MPC producer, replacing producer.solver "
        "(auto, riccati, daqp, osqp, cvxopt)",
    )
    r.add_argument(
        "--animate",
        action="store_true",
        help="also write trajectory.gif (and trajectory.mp4 when ffmpeg is on the PATH)",
    )
    r.set_defaults(func=cmd_run)
    c = sub.add_parser("check", help="validate a scenario file only")
    c.add_argument("scenario")
    c.set_defaults(func=cmd_check)
    rp = sub.add_parser("reproduce", help="the paper's examples, paper beside ours")
    rp.add_argument("--out", default="out/paper")
    rp.set_defaults(func=cmd_reproduce)
    for module in PLUGIN_COMMANDS:
        try:
            register = importlib.import_module(module).register
        except ModuleNotFoundError as exc:
            if exc.name != module:  # a missing dependency inside the module is a real error
                raise
            continue
        register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as exc:
        print(f"error: {exc.line()}", file=sys.stderr)
        return 2
    except NumericalError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
