"""Sweep files (TOML): the schema, validation, and the expansion of case ids into scenarios.

A sweep varies fields of one base scenario, named by dotted paths into the scenario as loaded
(``receiver.gain``, ``producer.goal``, ``towers.positions.2``, ``receiver.start.0``)::

    scenario = "../paper-lqr.toml"     # base scenario, relative to this file (or a shipped name)
    seed = 7                           # fixes every random draw; required with [random]
    goal_radius = 0.01                 # optional: "producer goal reached" is error < radius
    [grid]                             # full factorial, first field slowest
    "receiver.gain" = [0.2, 0.3, 0.4]
    [random]                           # n draws, uniform per component in [low, high)
    n = 100
    "receiver.start" = {low = [-20.0, -20.0], high = [60.0, 60.0]}

A field whose value is a table of a section (``world.noise``, ``producer.observation``) is
varied in [grid] by listing tables, one column whose cells are the tables' compact JSON::

    [grid]
    "world.noise" = [{kind = "none"}, {kind = "log-normal", sigma_db = 1.0}]
    "run.seed" = [0, 1, 2]

and, where the base scenario sets that table, its own fields by dotted paths
(``world.noise.sigma_db``), in [grid] or [random] alike. A whole section (``receiver``) is not
a field; nor are the detectors' names (``detectors.0.name``, ``.kind``, the list itself): they
name results.csv's detector columns (:attr:`Sweep.result_columns`).

Case ids are ``0 .. len(sweep) - 1``; case ``i`` is grid point ``i // n`` (row-major over the
grid fields in file order) combined with random draw ``i % n``, so every grid point meets the
same draws (common random numbers). Draw ``r`` of field ``path`` comes from its own generator,
``default_rng(SeedSequence(seed, spawn_key=(r, crc32(path))))``: a case's values depend on the
seed, the draw index and the path only -- not on the executor, the order cases are run in, or
the other fields -- and no list of cases is ever built.

Each case's run has its own seed (``run.seed``, the one seed of the run's noise), derived from
the sweep's seed and the case index alone, :func:`case_seed`:
``SeedSequence([seed, i]).generate_state(1)[0]``, a 32-bit integer (the sweep's seed is 0 when
the file sets none). Its entropy ``[seed, i]`` is not that of any draw's generator (``seed``
with a spawn key), so a case's noise is independent of its drawn values, and grid points that
meet the same draw (common random numbers) still meet different noise. A sweep that varies
``run.seed`` itself (``"run.seed" = [1, 2, 3]`` in ``[grid]``) runs each case with the seed it
gives, as any varied field. The seed is part of the case's scenario
(:meth:`Sweep.scenario_dict`), not a column of results.csv: it is recomputed from the case id.
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import itertools
import json
import math
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from illusion.config.scenario import (
    load_scenario,
    read_toml,
    scenario_from_dict,
    shipped_name,
    shipped_scenarios,
)
from illusion.errors import InputError, NumericalError, ScenarioError, UsageError, quote

#: Identifies the expansion rules and the results.csv layout; part of the sweep's digest.
#: ``/3``: each case's ``run.seed`` from :func:`case_seed`; ``/4``: each detector's ``tested``.
FORMAT = "illusion-sweep/4"
#: The scenario field of a run's seed, which each case sets (:func:`case_seed`).
SEED_PATH = "run.seed"
#: The result columns of results.csv, after ``case`` and the varied fields (docs: sweeps).
RESULT_COLUMNS = (
    "stages",
    "terminated",
    "all_plausible",
    "producer_goal_error",
    "belief_error",
    "reason",
)
#: Later result columns, after :data:`RESULT_COLUMNS` (the layout allows later columns):
#: the run's ``outcome`` and ``producer_goal_reached`` (with the case's ``run.goal_radius``).
LATER_COLUMNS = ("outcome", "producer_goal_reached")
#: Each detector's result columns, ``detectors.NAME.FIELD``, after :data:`LATER_COLUMNS` (only
#: for a base scenario with [[detectors]]): its alarms, its first alarm's stage (empty: none),
#: its alarm rate, alarms / the stages it had a finite statistic for (empty: no such stage),
#: and that count of stages tested (the pooled rate's denominator, :mod:`.conditions`).
DETECTOR_COLUMNS = ("alarms", "first_alarm", "alarm_rate", "tested")
#: Default radius of "producer goal reached": ``producer_goal_error < goal_radius``.
DEFAULT_GOAL_RADIUS = 0.01
#: Most cases in one sweep. A row of results.csv takes about 200 bytes and a case about
#: 10 ms of one core, so 10^7 cases are a 2 GB results.csv and some 14 hours on 2 cores: the
#: most this machine (2 cores, 24 GiB) sensibly runs in one folder. Split a bigger study.
MAX_CASES = 10_000_000
#: Bytes of results.csv per row, for the free-disk check before a sweep starts.
ROW_BYTES = 200

_TOP_KEYS = ("scenario", "seed", "goal_radius", "name", "grid", "random")
#: Top-level tables of a scenario file: a file with these is a scenario, not a sweep.
_SCENARIO_KEYS = ("towers", "receiver", "producer", "run", "world")


@dataclass(frozen=True)
class Field:
    """One varied scenario field.

    Attributes
    ----------
    path : str
        Dotted path into the scenario (``receiver.start``); list items by index.
    table : {"grid", "random"}
    shape : tuple of int
        ``()`` for a scalar, ``(2,)`` for a point, ``(3, 2)`` for three towers.
    values : tuple, grid only
        The listed values, as given in the file.
    low, high : nested lists of float, random only
        Bounds per component, of ``shape``.
    """

    path: str
    table: str
    shape: tuple[int, ...]
    values: tuple[Any, ...] = ()
    low: Any = None
    high: Any = None

    @property
    def columns(self) -> list[str]:
        """The results.csv columns of this field: ``path`` or ``path.i[.j]`` per component."""
        if not self.shape:
            return [self.path]
        return [".".join([self.path, *map(str, idx)]) for idx in np.ndindex(*self.shape)]

    def cells(self, value: Any) -> list[Any]:
        """``value``'s components in the order of :attr:`columns`."""
        return _leaves(value)

    def draw(self, seed: int, index: int) -> Any:
        """Draw ``index`` of this (random) field: a float, or nested lists of ``shape``."""
        key = (index, zlib.crc32(self.path.encode("utf-8")))
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))
        low, high = np.asarray(self.low, dtype=float), np.asarray(self.high, dtype=float)
        return rng.uniform(low, high, size=low.shape).tolist()

    def to_dict(self) -> dict[str, Any]:
        if self.table == "grid":
            return {"path": self.path, "values": list(self.values)}
        return {"path": self.path, "low": self.low, "high": self.high}


@dataclass(frozen=True, eq=False)
class Sweep:
    """A validated sweep: a base scenario, the varied fields and the seed.

    Build one with :func:`load_sweep` or :func:`sweep_from_dict`. ``len(sweep)`` is the number
    of cases; :meth:`case` and :meth:`scenario_dict` compute case ``i`` from ``i`` alone.
    """

    name: str
    base: dict[str, Any]
    grid: tuple[Field, ...] = ()
    random: tuple[Field, ...] = ()
    n: int = 0
    seed: int | None = None
    goal_radius: float = DEFAULT_GOAL_RADIUS
    file: str | None = None
    scenario_file: str | None = None

    @property
    def fields(self) -> tuple[Field, ...]:
        return self.grid + self.random

    @property
    def grid_shape(self) -> tuple[int, ...]:
        return tuple(len(f.values) for f in self.grid)

    @property
    def draws(self) -> int:
        """Random draws per grid point (1 without ``[random]``)."""
        return self.n if self.random else 1

    def __len__(self) -> int:
        return math.prod(self.grid_shape) * self.draws

    @property
    def detector_names(self) -> tuple[str, ...]:
        """The names of the base scenario's detectors (a detector's name defaults to its kind)."""
        return tuple(d["name"] for d in self.base.get("detectors") or ())  # validated: named

    @property
    def result_columns(self) -> tuple[str, ...]:
        """The run's columns of results.csv: :data:`RESULT_COLUMNS`, then the later ones, then
        :data:`DETECTOR_COLUMNS` of each detector (none without [[detectors]])."""
        detectors = (
            detector_column(name, key) for name in self.detector_names for key in DETECTOR_COLUMNS
        )
        return (*RESULT_COLUMNS, *LATER_COLUMNS, *detectors)

    @property
    def columns(self) -> list[str]:
        """The header of results.csv."""
        return ["case", *(c for f in self.fields for c in f.columns), *self.result_columns]

    def case(self, i: int) -> dict[str, Any]:
        """The overrides of case ``i``: ``{path: value}``, grid fields first."""
        if not 0 <= i < len(self):
            raise IndexError(f"case {i} out of range 0..{len(self) - 1}")
        point, draw = divmod(i, self.draws)
        index = np.unravel_index(point, self.grid_shape) if self.grid else ()
        out = {f.path: f.values[int(k)] for f, k in zip(self.grid, index, strict=True)}
        for f in self.random:
            out[f.path] = f.draw(self.seed, draw)
        return out

    def scenario_dict(self, i: int, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
        """The base scenario (as loaded, defaults filled) with case ``i``'s overrides applied.

        Its ``run.seed`` is :func:`case_seed` of the sweep's seed and ``i``, unless ``run.seed``
        is a varied field: then the case's value, as for any field.
        """
        data = copy.deepcopy(self.base)
        _set(data, SEED_PATH, case_seed(self.seed, i))  # a varied run.seed overrides it below
        for path, value in (overrides if overrides is not None else self.case(i)).items():
            _set(data, path, copy.deepcopy(value))
        return data

    def cells(self, overrides: dict[str, Any]) -> list[Any]:
        """The varied-field cells of a row, in :attr:`columns` order."""
        return [c for f in self.fields for c in f.cells(overrides[f.path])]

    def definition(self) -> dict[str, Any]:
        """Everything that decides the rows (JSON-able); its hash is :attr:`digest`."""
        return {
            "format": FORMAT,
            "scenario": self.base,
            "seed": self.seed,
            "grid": [f.to_dict() for f in self.grid],
            "random": {"n": self.n, "fields": [f.to_dict() for f in self.random]},
        }

    @property
    def digest(self) -> str:
        """SHA-256 of the canonical JSON of :meth:`definition`."""
        text = json.dumps(self.definition(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    def __repr__(self) -> str:
        varied = ", ".join(f.path for f in self.fields) or "nothing"
        base = self.base.get("name")
        return f"<Sweep {self.name!r}: {len(self)} cases of {base!r}, varying {varied}>"


def allow_long_cells() -> None:
    """Let :mod:`csv` read cells of any length (a run's per-stage statistics, one JSON list,
    are longer than its default limit of 131,072 characters for runs of ~10^4 stages)."""
    import csv

    csv.field_size_limit(max(csv.field_size_limit(), 2**31 - 1))


def detector_column(name: str, key: str) -> str:
    """The results.csv column of detector ``name``'s ``key``: ``detectors.NAME.KEY``."""
    return f"detectors.{name}.{key}"


def split_detector_column(column: str) -> tuple[str, str] | None:
    """``(NAME, KEY)`` of a column ``detectors.NAME.KEY`` (:func:`detector_column`), else None."""
    head, dot, key = column.rpartition(".")
    if not column.startswith("detectors.") or not dot or len(head) <= len("detectors."):
        return None
    return head[len("detectors.") :], key


def case_seed(seed: int | None, i: int) -> int:
    """The ``run.seed`` of case ``i`` of a sweep seeded ``seed`` (``None``: 0).

    ``SeedSequence([seed, i]).generate_state(1)[0]``: the first 32-bit word of the seed
    sequence whose entropy is the pair, so distinct cases (or sweep seeds) get unrelated seeds
    and a case's seed depends on nothing but the pair.
    """
    state = np.random.SeedSequence([0 if seed is None else seed, i]).generate_state(1)
    return int(state[0])


# -- loading ----------------------------------------------------------------------------------


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep TOML file (its ``scenario`` is relative to the file).

    Raises
    ------
    ScenarioError
        The first problem found, naming the file and the field (``grid.receiver.gain``); a bad
        base scenario names the scenario file and its field.
    """
    path = Path(path)
    try:
        data = read_toml(path)
    except RecursionError:  # nesting deeper than the parser's stack
        raise ScenarioError("", "invalid TOML: nested too deeply", str(path)) from None
    return sweep_from_dict(data, base_dir=path.parent, file=str(path), name=path.stem)


def sweep_from_dict(
    data: dict[str, Any],
    *,
    base_dir: str | Path = ".",
    file: str | None = None,
    name: str | None = None,
    base: dict[str, Any] | None = None,
) -> Sweep:
    """Validate a sweep given as a dictionary (as parsed from TOML).

    Parameters
    ----------
    data : dict
        The sweep file's tables.
    base_dir : path
        The folder ``data["scenario"]`` is relative to.
    file, name : str, optional
        The sweep file (for error messages) and the sweep's name.
    base : dict, optional
        A base scenario dictionary to use instead of loading ``data["scenario"]``.
    """
    try:
        return _parse(data, Path(base_dir), name or "sweep", base, file)
    except RecursionError:
        raise ScenarioError("", "nested too deeply", file) from None
    except ScenarioError as exc:
        path = exc.path if exc.path.isprintable() else repr(exc.path)  # one line, as written
        raise ScenarioError(path, exc.message, exc.file or file) from None


def _parse(data, base_dir: Path, name: str, base, file) -> Sweep:
    """Validate the sweep's tables, in the order its errors are reported.

    The top-level keys (:func:`_check_top_keys`), the base scenario (:func:`_base_scenario`),
    the name and goal radius (:func:`_name_and_radius`), the fields of [grid] and [random] and
    the sweep's size, the goal radius against the base's ``run.goal_radius``
    (:func:`_sweep_radius`), the seed (:func:`_seed`), and last every grid point's scenario.
    """
    _check_top_keys(data)
    base, scenario_file = _base_scenario(data, base_dir, base)
    name, goal_radius = _name_and_radius(data, name)
    valid = _valid_paths(base)
    grid = _grid(data.get("grid", {}), base, valid)
    random_table = data.get("random", {})
    if not isinstance(random_table, dict):
        raise ScenarioError("random", "expected a table: [random] with n and the fields")
    n, random = _random(random_table, base, valid)
    _check_overlaps(grid + random)
    _check_size(grid, n if random else 1)
    goal_radius = _sweep_radius(data, base, grid + random, goal_radius)
    seed = _seed(data, random)
    _check_grid_points(base, grid, random, scenario_file)
    return Sweep(
        name=name,
        base=base,
        grid=grid,
        random=random,
        n=n,
        seed=seed,
        goal_radius=float(goal_radius),
        file=file,
        scenario_file=scenario_file,
    )


def _check_top_keys(data) -> None:
    """Refuse a scenario file given as a sweep, a scenario's table, and any unknown key."""
    if any(key in data for key in _SCENARIO_KEYS) and not any(
        key in data for key in ("scenario", "grid", "random")
    ):
        raise ScenarioError(
            "",
            "this is a scenario file (use `illusion run`); a sweep file names its base "
            '`scenario = "FILE.toml"` and varies fields in [grid] and [random]',
        )
    for key in data:
        if key in _SCENARIO_KEYS:
            raise ScenarioError(
                str(key),
                f"[{key}] is a table of a scenario file, not of a sweep file; vary the base "
                f'scenario\'s fields in [grid] or [random] (e.g. "{key}.FIELD" = [...])',
            )
        if key not in _TOP_KEYS:
            raise ScenarioError(str(key), f"unknown key {key!r}{_hint(str(key), _TOP_KEYS)}")


def _base_scenario(data, base_dir: Path, base) -> tuple[dict, str | None]:
    """The base scenario's dictionary, validated, and the file it came from (``None``: given).

    ``data["scenario"]`` is a file relative to ``base_dir`` (a local file wins, as for
    ``illusion run``) or a shipped scenario's name; a ``base`` given is validated instead.
    """
    if base is not None:
        return scenario_from_dict(base).to_dict(), None
    if "scenario" not in data:
        raise ScenarioError("scenario", "missing required key (the base scenario file)")
    if not isinstance(data["scenario"], str):
        raise ScenarioError("scenario", "expected a file name (a string)")
    scenario_path = base_dir / data["scenario"]
    if scenario_path.is_file():  # a local file wins, as for `illusion run`
        scenario_file = str(scenario_path)
        return load_scenario(scenario_path).to_dict(), scenario_file  # errors name that file
    scenario_file = shipped_name(data["scenario"])
    if scenario_file is not None:
        return load_scenario(scenario_file).to_dict(), scenario_file
    shipped = ", ".join(shipped_scenarios())
    raise ScenarioError(
        "scenario", f"no such file: {scenario_path}, nor a shipped scenario ({shipped})"
    )


def _name_and_radius(data, name: str) -> tuple[str, Any]:
    """The sweep's name (one printable line) and ``goal_radius`` (positive, finite) as given."""
    name = data.get("name", name)
    if not isinstance(name, str):
        raise ScenarioError("name", "expected a string")
    if not name or not name.isprintable() or len(name) > 200:
        raise ScenarioError("name", f"must be one line of printable text, got {name[:200]!r}")
    goal_radius = data.get("goal_radius", DEFAULT_GOAL_RADIUS)
    if not _is_number(goal_radius) or not math.isfinite(goal_radius) or goal_radius <= 0:
        raise ScenarioError("goal_radius", f"must be a positive finite number, got {goal_radius!r}")
    return name, goal_radius


def _sweep_radius(data, base: dict, fields: tuple[Field, ...], goal_radius: Any) -> Any:
    """The goal radius of the sweep, against a base scenario that sets ``run.goal_radius``.

    The sweep's ``goal_radius`` sets the base's ``run.goal_radius`` (in ``base``, in place);
    without one the base's is the sweep's; refused when ``run.goal_radius`` is varied too.
    """
    if "goal_radius" not in base.get("run", {}):
        return goal_radius
    if "goal_radius" in data and any(f.path == "run.goal_radius" for f in fields):
        raise ScenarioError("goal_radius", "run.goal_radius is varied too; set one or the other")
    if "goal_radius" in data:
        base["run"]["goal_radius"] = float(goal_radius)
        return goal_radius
    return base["run"]["goal_radius"]


def _seed(data, random: tuple[Field, ...]) -> int | None:
    """The sweep's seed: a non-negative integer, required when [random] draws fields."""
    seed = data.get("seed")
    if seed is None and random:
        raise ScenarioError("seed", "missing required key (it fixes every random draw)")
    if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool) or seed < 0):
        raise ScenarioError("seed", f"must be a non-negative integer, got {seed!r}")
    return seed


def _grid(table: Any, base: dict, valid: list[str]) -> tuple[Field, ...]:
    if not isinstance(table, dict):
        raise ScenarioError("grid", 'expected a table: [grid] with "field.path" = [values]')
    fields = []
    for path, values in _dotted(table, stop=lambda v: not isinstance(v, dict)):
        where = f"grid.{path}"
        current = _check_path(path, valid, where, base)
        if not isinstance(values, list) or not values:
            raise ScenarioError(where, "expected a non-empty list of values")
        _check_leaf(path, current, where, values)
        shapes = [_shape(v) for v in values]
        for k, s in enumerate(shapes):
            if s is None:
                raise ScenarioError(f"{where}.{k}", "a ragged list (rows of unequal length)")
        if current is not None and len(shapes[0]) != len(_shape(current) or ()):
            raise ScenarioError(where, _depth_message(current, values))
        for k, s in enumerate(shapes):
            if s != shapes[0]:
                raise ScenarioError(
                    f"{where}.{k}",
                    f"shape {s} differs from value 0's {shapes[0]}: every value of a field "
                    "gets the same columns",
                )
        fields.append(Field(path=path, table="grid", shape=shapes[0], values=tuple(values)))
    return tuple(fields)


def _random(table: dict, base: dict, valid: list[str]) -> tuple[int, tuple[Field, ...]]:
    """The number of draws and the fields of [random], each checked by :func:`_random_field`."""
    body = {k: v for k, v in table.items() if k != "n"}
    is_bounds = lambda v: not isinstance(v, dict) or "low" in v or "high" in v  # noqa: E731
    fields = [
        _random_field(path, spec, base, valid) for path, spec in _dotted(body, stop=is_bounds)
    ]
    n = table.get("n")
    if not fields:
        if n is not None:
            raise ScenarioError(
                "random", 'no fields to draw; add e.g. "receiver.gain" = {low = 0.1, high = 0.6}'
            )
        return 0, ()
    if n is None:
        raise ScenarioError("random.n", "missing required key (the number of draws)")
    if not isinstance(n, int) or isinstance(n, bool):
        raise ScenarioError("random.n", f"expected an integer, got {n!r}")
    if n < 1:
        raise ScenarioError("random.n", f"must be at least 1, got {n}")
    return n, tuple(fields)


def _random_field(path: str, spec: Any, base: dict, valid: list[str]) -> Field:
    """One field of [random]: its path, its bounds ``{low, high}`` and the range between them.

    The bounds are numbers or lists of numbers of one shape (:func:`_random_bounds`), with
    ``low <= high`` per component and a finite width (:func:`_check_range`), for a real field
    of the base of the same depth (:func:`_check_drawable`).
    """
    where = f"random.{path}"
    current = _check_path(path, valid, where, base)
    _check_leaf(path, current, where)
    low, high = _random_bounds(where, spec)
    _check_range(where, low, high)
    if current is not None:
        _check_drawable(where, current, low)
    low = _floats(low)
    high = _floats(high)
    return Field(path=path, table="random", shape=_shape(low), low=low, high=high)


def _random_bounds(where: str, spec: Any) -> tuple[Any, Any]:
    """``spec``'s ``low`` and ``high``: finite numbers or lists of them, of one shape."""
    if not isinstance(spec, dict):
        raise ScenarioError(where, "expected {low = ..., high = ...}")
    for key in spec:
        if key not in ("low", "high"):
            raise ScenarioError(f"{where}.{key}", f"unknown key {key!r}; expected low and high")
    for key in ("low", "high"):
        if key not in spec:
            raise ScenarioError(f"{where}.{key}", "missing required key")
    low, high = spec["low"], spec["high"]
    for key, bound in (("low", low), ("high", high)):
        leaves = _leaves(bound)
        if _shape(bound) is None or not all(_is_number(x) for x in leaves):
            raise ScenarioError(f"{where}.{key}", "expected a number or a list of numbers")
        if not all(math.isfinite(x) for x in leaves):
            raise ScenarioError(f"{where}.{key}", "must be finite (not NaN or infinite)")
    if _shape(low) != _shape(high):
        raise ScenarioError(where, f"low has shape {_shape(low)} but high has shape {_shape(high)}")
    return low, high


def _check_range(where: str, low: Any, high: Any) -> None:
    """Per component, ``low <= high`` and ``high - low`` finite (a uniform draw's range)."""
    for idx, (lo, hi) in enumerate(zip(_leaves(low), _leaves(high), strict=True)):
        at = f"[{idx}]" if _shape(low) else ""
        if lo > hi:
            raise ScenarioError(where, f"low{at} = {lo!r} > high{at} = {hi!r}")
        if not math.isfinite(float(hi) - float(lo)):
            raise ScenarioError(
                where,
                f"high{at} - low{at} overflows ({hi!r} - {lo!r}): draws need a finite range",
            )


def _check_drawable(where: str, current: Any, low: Any) -> None:
    """The base's value ``current`` can be drawn: not text, not integers, the bounds' depth."""
    if any(isinstance(x, str) for x in _leaves(current)):
        raise ScenarioError(where, f"cannot draw numbers for a text field ({current!r})")
    if any(isinstance(x, int) and not isinstance(x, bool) for x in _leaves(current)):
        raise ScenarioError(
            where, "an integer field cannot be drawn uniformly; list its values in [grid]"
        )
    if len(_shape(low)) != len(_shape(current) or ()):
        raise ScenarioError(where, _depth_message(current, [low], bounds=True))


def _check_leaf(path: str, current: Any, where: str, values: list[Any] | None = None) -> None:
    """Refuse varying a whole table (``receiver``): a sweep varies leaf fields (or list items).

    A table-valued field of a section (``world.noise``: a dot in its path) may be listed in
    [grid] as tables (``values`` all dicts); it cannot be drawn in [random] (``values`` None).
    A detector's name or kind, or the detector list, is never varied (:func:`_check_named`).
    """
    _check_named(path, where)
    table_values = values is not None and all(isinstance(v, dict) for v in values)
    if isinstance(current, dict) and not ("." in path and table_values):
        keys = ", ".join(f"{path}.{k}" for k in current)
        raise ScenarioError(
            where, f"{path!r} is a table, not a field; vary its fields instead ({keys})"
        )


def _check_named(path: str, where: str) -> None:
    """Refuse ``detectors``, ``detectors.N``, ``detectors.N.name`` and ``detectors.N.kind``."""
    parts = path.split(".")
    if parts[0] == "detectors" and (len(parts) <= 2 or parts[2] in ("name", "kind")):
        raise ScenarioError(
            where,
            "the detectors' names and kinds name results.csv's detector columns; vary their "
            "other fields (detectors.0.false_alarm), or sweep each detector set on its own",
        )


#: Most grid points whose combinations are validated before a sweep starts: each point's
#: scenario passes the schema (about 0.4-0.5 ms measured on the development machine, so
#: 5,000 points are some 2-3 s, up to three times that with [random]'s three corners; their
#: parts are built within :data:`MAX_CHECK_EVALUATIONS`). Every value of every grid field is
#: always validated (with the other fields at their first value); beyond this many points, a
#: combination of values that are each valid but invalid together (a horizon too long for a
#: max_stages) stays a failed row.
MAX_CHECKED_POINTS = 5_000

#: The most work the parts built before a sweep starts may take, in evaluations of the
#: sensor model (:mod:`illusion.detectors.calibration`'s unit, about 25 us each): 2e5, some
#: 5 s. A point's parts cost :data:`BUILD_EVALUATIONS`, plus the counted work of the
#: calibration's pilot (its first 20 honest stages) when the point's honest runs are new
#: (another ``[receiver]``, ``[world]`` or ``[towers]``): about 70 evaluations for a CUSUM
#: on a three-tower Kalman filter (3-7 ms with the build), 680 for a calibrated residual
#: under 0.5 dB shadowing (17-32 ms), 8e4 under 100 dB (1.4 s). The budget is spent on the
#: points through grid point 0 first (the ``k``-th value of every field before the
#: ``k + 1``-th of any), then on the other points; beyond it a point's schema is still
#: validated, and what only building its parts refuses stays a failed row. It is counted,
#: not timed: the same points are built on every machine. Measured on noise-naive with a
#: 70 x 70 grid over ``receiver.process_noise`` and ``world.motion_noise`` (4,900 points, 2
#: shared cores): with a CUSUM, 1,813 points built, 8.5 s of checks in all (every point
#: built, as before the bound: 18.5 s); with a calibrated residual, 278 built, 6.8 s (before:
#: about 80 s, from 15.3 s for 900 points).
MAX_CHECK_EVALUATIONS = 2e5

#: What one point's parts cost beside a pilot, in evaluations: the schema and the parts of the
#: shipped scenarios take 0.6-1.7 ms measured (the schema 0.4-0.5 ms, the parts 0.14-1.2
#: ms, the stealth producer's the most), about 1 ms: 40 evaluations of 25 us.
BUILD_EVALUATIONS = 40.0


@dataclass
class _CheckWork:
    """The work of the parts built so far by a sweep's checks, in evaluations of the sensor
    model (:data:`MAX_CHECK_EVALUATIONS`); ``builds`` counts them."""

    spent: float = 0.0
    builds: int = 0

    def allows(self) -> bool:
        """Whether another point's parts may be built (the last may pass the budget by one
        point's work: at most three corners' builds and pilots)."""
        return self.spent < MAX_CHECK_EVALUATIONS


def _check_grid_points(
    base: dict, grid: tuple[Field, ...], random: tuple[Field, ...], scenario_file: str | None
) -> None:
    """Validate the grid's scenarios before any case runs: grid values are fixed in the file.

    A point is valid when ``illusion run`` would start it: its scenario passes the schema and
    its parts build and fit together (:func:`illusion.config.build.build_parts`, without
    calibrating, as ``illusion check``), the parts within the budget of
    :data:`MAX_CHECK_EVALUATIONS` (:class:`_CheckWork`). First the points through grid point
    0: each value ``k`` of each field with the other fields at their first value (``sum
    len(values)`` real grid points, taken the ``k``-th value of every field before the
    ``k + 1``-th of any; an error of the field itself names it and the value's index,
    ``grid."receiver.gain".1``), then every other grid point up to :data:`MAX_CHECKED_POINTS`
    points (an error names the point). With ``[random]``, a grid point is refused only if it
    is invalid with the random fields at the centre of their box, at its low corner and at
    its high corner alike, for a field that is not drawn: a random draw that happens to be
    invalid (``K_r = 0`` inside ``[-1, 1]``, a tolerance drawn <= 0) is a failed row of the
    results, not an error of the file. Without [grid] the base scenario itself is the one
    point (an error names its field, in ``scenario_file``).
    """
    data = copy.deepcopy(base)  # each point's overrides are set in place, replacing the last
    corners = _random_corners(random)
    work = _CheckWork()
    if not grid:
        error = _point_error(data, {}, corners, work)
        if error is not None:
            raise ScenarioError(error.path, error.message, error.file or scenario_file)
        return
    first = {f.path: f.values[0] for f in grid}
    depth = max(len(f.values) for f in grid)
    for k in range(depth):  # value k of every field, then value k + 1
        for f in grid:
            if k >= len(f.values) or (k == 0 and f is not grid[0]):
                continue  # point 0 is checked once
            error = _point_error(data, {**first, f.path: f.values[k]}, corners, work)
            if error is not None:
                alone = _within(error.path, (f.path,))
                point = [(f, k)] if alone else [(g, k if g is f else 0) for g in grid]
                raise _grid_error(point, error)
    if len(grid) == 1 or math.prod(len(f.values) for f in grid) > MAX_CHECKED_POINTS:
        return
    for index in itertools.product(*(range(len(f.values)) for f in grid)):
        if sum(1 for k in index if k) <= 1:
            continue  # through point 0: checked above
        overrides = {f.path: f.values[k] for f, k in zip(grid, index, strict=True)}
        error = _point_error(data, overrides, corners, work)
        if error is not None:
            raise _grid_error(list(zip(grid, index, strict=True)), error)


def _random_corners(random: tuple[Field, ...]) -> list[dict[str, Any]]:
    """The random fields' values at the centre, the low and the high corner of their box."""
    if not random:
        return [{}]
    centre = {f.path: (np.asarray(f.low) / 2 + np.asarray(f.high) / 2).tolist() for f in random}
    return [centre, {f.path: f.low for f in random}, {f.path: f.high for f in random}]


def _point_error(
    data: dict, overrides: dict[str, Any], corners: list[dict[str, Any]], work: _CheckWork
) -> ScenarioError | None:
    """Why the point ``overrides`` is invalid whatever the random draws, or ``None``.

    Invalid: refused by the schema (:func:`_schema_refusal`) or, while ``work`` allows, by
    building its parts (:func:`_refusal`). ``None`` when the point is valid at some corner,
    or when every corner's error is in a random field (the draws decide: invalid draws are
    failed rows).
    """
    errors = []
    build = work.allows()  # one decision for the point's corners
    for corner in corners:
        for path, value in {**overrides, **corner}.items():
            _set(data, path, value)
        scenario, error = _schema_refusal(data)
        if error is None and build:
            error = _refusal(scenario, work)
        if error is not None:
            errors.append(error)
            continue
        return None
    drawn = tuple(corners[0])
    return next((e for e in errors if not _within(e.path, drawn)), None)


def _schema_refusal(data: dict) -> tuple[Any, ScenarioError | None]:
    """The scenario ``data`` validated by the schema, or ``None`` and why it is refused."""
    try:
        return scenario_from_dict(data, warn=False), None
    except ScenarioError as exc:
        return None, exc
    except InputError as exc:
        return None, ScenarioError(exc.path, exc.message)


def _refusal(scenario: Any, work: _CheckWork) -> ScenarioError | None:
    """What ``illusion run`` (and ``illusion check``) would refuse of ``scenario`` (valid by
    the schema) before its first stage, or ``None``: every part built without calibrating
    (:func:`illusion.config.build.build_parts`; the calibration's pilot is run, and its work
    counted on ``work``). Refused, as ``run`` refuses them with exit 2: bad input
    (:class:`~illusion.errors.InputError`) and a usage error
    (:class:`~illusion.errors.UsageError`). A part whose set-up fails numerically (a
    :class:`~illusion.errors.NumericalError`: a Riccati equation with no stabilising
    solution; an :class:`~illusion.errors.InfeasibleError` is one) is not bad input, and
    ``run`` exits 1 for it: its case is run, and its row says so. Any other error is raised.
    """
    from illusion.config.build import build_parts  # loads SciPy: only for a sweep's checks
    from illusion.detectors.calibration import pilot_evaluations

    before = pilot_evaluations()
    try:
        build_parts(scenario, calibrate=False)
    except ScenarioError as exc:
        return exc
    except InputError as exc:
        return ScenarioError(exc.path, exc.message)
    except UsageError as exc:
        return ScenarioError("", exc.line())
    except NumericalError:
        return None
    finally:
        work.builds += 1
        work.spent += BUILD_EVALUATIONS + (pilot_evaluations() - before)
    return None


def _within(path: str, fields: tuple[str, ...]) -> bool:
    """Whether ``path`` is one of ``fields`` or a part of one (``receiver.start.0``)."""
    return any(path == f or path.startswith(f + ".") for f in fields)


def _grid_error(point: list[tuple[Field, int]], error: ScenarioError) -> ScenarioError:
    """``grid."receiver.gain".1: what is wrong`` for a value (or a point) of the grid."""
    where = " with ".join(f"grid.{quote(f.path)}.{k}" for f, k in point)
    if len(point) == 1 and error.path == point[0][0].path:
        return ScenarioError(where, error.message)
    if len(point) == 1 and error.path.startswith(point[0][0].path + "."):
        return ScenarioError(where + error.path[len(point[0][0].path) :], error.message)
    return ScenarioError(where, error.line())


def _check_size(grid: tuple[Field, ...], draws: int) -> None:
    """Refuse a sweep of more than :data:`MAX_CASES` cases, naming the table that makes it."""
    bound = f"at most {MAX_CASES:,} cases in one sweep (about {MAX_CASES * ROW_BYTES / 1e9:g} GB"
    bound += " of results.csv and hours of 2 cores); split the study into several sweeps"
    points = math.prod(len(f.values) for f in grid)
    if draws > MAX_CASES:
        raise ScenarioError("random.n", f"{draws:,} draws: {bound}")
    if points > MAX_CASES:
        sizes = " x ".join(str(len(f.values)) for f in grid)
        raise ScenarioError("grid", f"{sizes} = {points:,} grid points: {bound}")
    if points * draws > MAX_CASES:
        raise ScenarioError(
            "random.n", f"{points:,} grid points x {draws:,} draws = {points * draws:,}: {bound}"
        )


def _check_overlaps(fields: tuple[Field, ...]) -> None:
    seen: dict[str, str] = {}
    for f in fields:
        for path, table in seen.items():
            if f.path == path:
                raise ScenarioError(
                    f"{f.table}.{f.path}",
                    f"varied in both [{table}] and [{f.table}]; vary each field in one table",
                )
            if f.path.startswith(path + ".") or path.startswith(f.path + "."):
                raise ScenarioError(
                    f"{f.table}.{f.path}", f"overlaps {table}.{path}: vary a field or its parts"
                )
        seen[f.path] = f.table


# -- helpers ----------------------------------------------------------------------------------


def _dotted(table: dict, stop, prefix: str = ""):
    """``(dotted path, value)`` of a table whose keys may be quoted paths or nested tables."""
    for key, value in table.items():
        path = f"{prefix}{key}"
        if stop(value):
            yield path, value
        else:
            yield from _dotted(value, stop, path + ".")


def _valid_paths(base: dict) -> list[str]:
    """Every path a sweep may vary: the scenario's keys and list items, but not ``name``."""
    out: list[str] = []

    def walk(node: Any, prefix: str) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                out.append(prefix + key)
                walk(value, prefix + key + ".")
        elif isinstance(node, list):
            for k, value in enumerate(node):
                out.append(prefix + str(k))
                walk(value, prefix + str(k) + ".")

    walk({k: v for k, v in base.items() if k != "name"}, "")
    return out


def _check_path(path: str, valid: list[str], where: str, base: dict) -> Any:
    """The base value at ``path`` (``None`` if unset), or an error naming the nearest path."""
    if path not in valid:
        raise ScenarioError(where, f"unknown scenario field {path!r}{_hint(path, valid)}")
    return _get(base, path)


def _hint(key: str, valid) -> str:
    near = difflib.get_close_matches(key, list(valid), n=1, cutoff=0.0)
    return f"; did you mean {near[0]!r}?" if near else ""


def _get(data: Any, path: str) -> Any:
    for part in path.split("."):
        data = data[int(part)] if isinstance(data, list) else data[part]
    return data


def _set(data: Any, path: str, value: Any) -> None:
    *parents, last = path.split(".")
    for part in parents:
        data = data[int(part)] if isinstance(data, list) else data[part]
    if isinstance(data, list):
        data[int(last)] = value
    else:
        data[last] = value


def _shape(value: Any) -> tuple[int, ...] | None:
    """The array shape of a scalar or nested lists; ``None`` if ragged."""
    if not isinstance(value, list):
        return ()
    if not value:
        return (0,)
    inner = [_shape(v) for v in value]
    if any(s is None or s != inner[0] for s in inner):
        return None
    return (len(value), *inner[0])


def _leaves(value: Any) -> list[Any]:
    if isinstance(value, list):
        return [x for v in value for x in _leaves(v)]
    return [value]


def _floats(value: Any) -> Any:
    if isinstance(value, list):
        return [_floats(v) for v in value]
    return float(value)


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _depth_message(current: Any, values: list[Any], bounds: bool = False) -> str:
    want = len(_shape(current) or ())
    kind = {0: "a number", 1: "a list of numbers"}.get(want, f"nested lists of depth {want}")
    if bounds:
        return f"low and high must each be {kind}, like the base scenario's {current!r}"
    hint = ""
    if want == 1 and all(not isinstance(v, list) for v in values):
        hint = f"; to list one value, write [{values!r}]"
    return f"each value must be {kind}, like the base scenario's {current!r}{hint}"
