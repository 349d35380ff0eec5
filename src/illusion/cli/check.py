"""``illusion check SCENARIO``: validate a scenario file; prints one line, writes nothing.

``check`` refuses exactly what ``run`` refuses before its first stage: beyond the schema it
builds every part (:func:`illusion.config.build.build_parts`: the receiver, the producer
facing it, the world, the detectors, and how they fit together), without running the loop
and without calibrating a detector's threshold by simulation (whose cost it checks,
:func:`illusion.detectors.calibration.check_calibration`, which runs at most a short pilot of
honest stages). Building the parts loads SciPy and the QP back-ends; no figure library is
loaded.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from illusion.cli.console import one_line

if TYPE_CHECKING:
    from illusion.config.scenario import Scenario

#: The help of a SCENARIO argument (``run`` and ``check``).
SCENARIO_HELP = "a scenario file (TOML), or the name of a shipped one (paper-lqr)"


def load(path: str, solver: str | None = None) -> Scenario:
    """Load a scenario; ``--solver`` replaces ``producer.solver`` (validated like the file)."""
    from illusion.config.scenario import load_scenario

    scenario = load_scenario(path)
    if solver is not None:  # warns only if the solver does not apply (an LQR producer)
        scenario = scenario.with_changes({"producer.solver": solver}, file=f"{path} (--solver)")
    return scenario


def load_parts(scenario: Scenario, file: str, *, calibrate: bool):
    """``build_parts(scenario, calibrate=...)``, its errors attributed to ``file``: the load
    path that ``check`` and ``run`` share (``run`` calibrates, ``check`` does not)."""
    from illusion.config.build import build_parts
    from illusion.errors import InputError, ScenarioError

    try:
        return build_parts(scenario, calibrate=calibrate)
    except InputError as exc:
        raise ScenarioError(exc.path, exc.message, exc.file or file) from None


def cmd_check(args: argparse.Namespace) -> int:
    """``SCENARIO: ok (MODEL receiver, POLICY producer)``; exit 0. Exit 2 for whatever
    ``illusion run`` would refuse before its first stage (module docstring)."""
    scenario = load(args.scenario)
    load_parts(scenario, args.scenario, calibrate=False)
    kinds = f"{scenario.receiver.model} receiver, {scenario.producer.policy} producer"
    print(f"{one_line(args.scenario)}: ok ({kinds})")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``check`` to the ``illusion`` command line."""
    c = subparsers.add_parser(
        "check",
        help="validate a scenario file only",
        description="Validate a scenario file; prints one line, writes nothing.",
    )
    c.add_argument("scenario", help=SCENARIO_HELP)
    c.set_defaults(func=cmd_check)
