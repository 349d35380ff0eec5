"""``illusion reach SCENARIO --stages K --out DIR``: the true positions a producer can force.

The exact set of true positions reachable after ``K`` actions while every I-state stays
plausible to the receiver's gate (:mod:`illusion.studies.reach`); with ``--believed-arrived``
the receiver also believes it reached its goal. Writes ``DIR/reach.json`` and
``DIR/reach.{png,svg}`` as one set (:class:`illusion.io.FileSet`, ``reach.json`` last).
Exit codes: 0 done (an empty set is a result); 2 bad input (a receiver without a gate,
``--stages``, ``--out``); 1 a question outside the model (admissible sequences leave the
coordinate bound within K stages) or an LP that cannot resolve the gate, one ``error:`` line
and no files written, or a file that cannot be written (the line names it; the folder keeps
its previous set).
"""

from __future__ import annotations

import argparse

from illusion.cli.check import SCENARIO_HELP, load, load_parts
from illusion.cli.console import one_line, wrote


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``reach`` to the ``illusion`` command line."""
    p = subparsers.add_parser(
        "reach",
        help="the true positions a producer can force in K stages, every I-state plausible",
        description="The exact set of true positions the producer can force within K stages "
        "while every I-state stays plausible to the receiver's gate (positions at stage "
        "K + 1, after K actions); writes reach.json, reach.png and reach.svg into --out.",
    )
    p.add_argument("scenario", help=SCENARIO_HELP + " with a gated receiver")
    p.add_argument("--stages", type=int, required=True, help="K, the number of actions")
    p.add_argument("--out", required=True, help="folder for reach.json, reach.png, reach.svg")
    p.add_argument(
        "--believed-arrived",
        action="store_true",
        help="also: the receiver's belief error is exactly zero after the K-th action",
    )
    p.set_defaults(func=cmd_reach)


def cmd_reach(args: argparse.Namespace) -> int:
    """Compute the set, write its files as one set, print its area and the files written."""
    import numpy as np

    from illusion.cli.outputs import REACH_FILES
    from illusion.errors import (
        InfeasibleError,
        InputError,
        NumericalError,
        ScenarioError,
        UsageError,
    )
    from illusion.io import FileSet, check_output_folder, write_json
    from illusion.studies.reach import MAX_STAGES, Reach, figure_reach, reachable_set
    from illusion.viz.plots import save_figure

    out = check_output_folder(args.out)
    if not 1 <= args.stages <= MAX_STAGES:
        raise UsageError(f"must be within 1 .. {MAX_STAGES}, got {args.stages}", "--stages")
    scenario = load(args.scenario)
    # Refused as `illusion check` and `run` refuse it (every part built, nothing calibrated);
    # the set itself depends on the receiver alone.
    receiver = load_parts(scenario, args.scenario, calibrate=False).receiver
    start = np.array(scenario.receiver.start, dtype=float)
    try:
        reach = reachable_set(receiver, start, args.stages, believed_arrived=args.believed_arrived)
        reason = None
    except InfeasibleError as exc:
        reach = Reach(
            args.stages,
            np.zeros((0, 2)),
            np.zeros((0, args.stages, 2)),
            True,
            args.believed_arrived,
        )
        reason = str(exc)
    except InputError as exc:
        raise ScenarioError(exc.path, exc.message, args.scenario) from None
    except NumericalError as exc:  # no answer: nothing written, the folder keeps its set
        raise NumericalError(f"{scenario.name}: {exc}") from None
    doc = {**reach.to_json(), "scenario": scenario.name}
    if reason is not None:
        doc["reason"] = reason
    fig = figure_reach(reach, receiver, start, scenario.producer.goal, title=scenario.name)
    with FileSet(out, members=REACH_FILES, marker="reach.json") as files:
        write_json(files.stage / "reach.json", doc)
        for ext in ("png", "svg"):
            save_figure(fig, files.stage / f"reach.{ext}")
    if reason:
        what = "empty: " + reason
    else:
        what = f"{len(reach.vertices)} vertices, area {reach.area:.6g}"
        if not reach.exact:
            what += f" (not exact: {reach.note})"
    print(one_line(f"{scenario.name}: reachable after {args.stages} actions: {what}"))
    print(wrote(files.written))
    return 0
