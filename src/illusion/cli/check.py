"""``illusion check SCENARIO``: validate a scenario file; prints one line, writes nothing.

Loads no figure library: the scenario is read and validated by :mod:`illusion.config`.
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


def cmd_check(args: argparse.Namespace) -> int:
    """``SCENARIO: ok (MODEL receiver, POLICY producer)``; exit 0.

    Beyond the schema, the receiver is built (its sensor model and its parts' own checks: a
    Kalman receiver without a noise model is refused here, as by ``run``); the producer and
    the detectors are not (their set-up loads SciPy, which ``check`` never does).
    """
    from illusion.config.build import build_receiver
    from illusion.errors import InputError, ScenarioError

    scenario = load(args.scenario)
    try:
        build_receiver(scenario)
    except InputError as exc:
        raise ScenarioError(exc.path, exc.message, exc.file or args.scenario) from None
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
