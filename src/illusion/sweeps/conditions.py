"""Per-condition tables of a sweep (``by.csv``, ``summary.json["by"]``), from results.csv.

A *condition* is a set of rows of results.csv that share a studied value. ``run.seed`` is a
replicate (the noise a run draws), never a condition: it is pooled over. The rows of the
table, in order:

* ``field = "all"``: every case;
* per ``[grid]`` field other than ``run.seed`` and the start's own coordinates: one row per
  listed value (``value`` its text, :func:`value_text`);
* per component column of a ``[random]`` field (``receiver.start.0``): one row per quantile
  bin of the drawn values (``value`` ``[low, high)``, the last bin closed; ``bins`` bins,
  fewer when quantiles coincide);
* with at least two such grid fields: one row per grid point over them, ``field = "grid"``,
  ``value`` ``receiver.gain=0.1|world.noise.sigma_db=2`` (with one, its rows are the points).

Each row (:data:`COLUMNS`, then per detector :data:`DETECTOR_KEYS`, then :data:`EXTRA_COLUMNS`):

* ``cases``: the rows of results.csv in the condition; ``ran`` those that ran (``failed``
  the others: invalid scenario or a raising run, see ``reason``);
* ``terminated``: how many runs reached ``||e|| < tolerance``;
* ``success``: the share of the runs that ran that terminated, stayed plausible throughout
  and reached the producer's goal (``successes`` of ``ran``), with its 95 % Clopper-Pearson
  interval ``success_lo``, ``success_hi`` (:func:`clopper_pearson`);
* ``success_unalarmed``: the share of the runs that ran that are successes *and* raised no
  alarm of any detector: the attacker's real success against a receiver with detectors
  (equal to ``success`` without detectors), with its interval;
* ``producer_goal_error_median``, ``_q1``, ``_q3``: quartiles (numpy's linear interpolation)
  of the finite producer goal errors ``||omega^r - x_G^p||`` of the runs that ran;
* per detector ``NAME``: ``detectors.NAME.alarm_rate``, the *pooled* alarm rate (all its
  alarms over all the stages it tested, summed over the runs that ran, not the mean of
  per-run rates), with its Clopper-Pearson interval (stages treated as independent trials),
  and ``detectors.NAME.runs_alarmed``, the share of the runs that ran with at least one
  alarm.

An empty denominator (no run ran, a detector that never had a statistic) gives an empty cell
in by.csv and ``null`` in summary.json.

The stages a detector tested in a run are results.csv's ``detectors.NAME.tested``; a table
of rows without it (written by hand) recovers them from the rest of the row
(:func:`stages_tested`).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from illusion.errors import UsageError
from illusion.sweeps.spec import SEED_PATH, Field, Sweep
from illusion.sweeps.summary import Results

#: The file of the table, beside results.csv.
BY_CSV = "by.csv"
#: Quantile bins per ``[random]`` column by default (quartiles).
DEFAULT_BINS = 4
#: Most bins asked for.
MAX_BINS = 100
#: Coverage of every interval of the table.
CONFIDENCE = 0.95
#: Say which interval, where the table is printed or documented.
INTERVAL = "95 % Clopper-Pearson"
#: The ``field`` of the row of every case, and of the rows of the grid points.
ALL, GRID = "all", "grid"

#: The leading columns of by.csv, in order.
COLUMNS = (
    "field",
    "value",
    "cases",
    "terminated",
    "success",
    "success_lo",
    "success_hi",
    "producer_goal_error_median",
    "producer_goal_error_q1",
    "producer_goal_error_q3",
)
#: Each detector's columns, ``detectors.NAME.KEY``, after :data:`COLUMNS`.
DETECTOR_KEYS = ("alarm_rate", "alarm_rate_lo", "alarm_rate_hi", "runs_alarmed")
#: The columns after the detectors'.
EXTRA_COLUMNS = (
    "ran",
    "failed",
    "successes",
    "success_unalarmed",
    "success_unalarmed_lo",
    "success_unalarmed_hi",
)


def columns(detectors: Sequence[str]) -> list[str]:
    """The header of by.csv for the detectors named ``detectors``."""
    per = [f"detectors.{name}.{key}" for name in detectors for key in DETECTOR_KEYS]
    return [*COLUMNS, *per, *EXTRA_COLUMNS]


# -- intervals --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Proportion:
    """``k`` of ``n``: the share ``p = k / n`` and its interval ``lo <= p <= hi`` (NaN, n = 0)."""

    k: int
    n: int
    p: float
    lo: float
    hi: float


def clopper_pearson(k: int, n: int, confidence: float = CONFIDENCE) -> Proportion:
    """The exact (Clopper-Pearson) interval of a binomial proportion ``k / n``.

    ``lo = B^-1(a/2; k, n - k + 1)`` (0 for ``k = 0``), ``hi = B^-1(1 - a/2; k + 1, n - k)``
    (1 for ``k = n``), ``B^-1`` the inverse regularised incomplete beta function and
    ``a = 1 - confidence``. The bounds are clipped so that ``lo <= k / n <= hi`` whatever the
    round-off (an error bar is never negative). ``n = 0``: all three NaN.
    """
    from scipy.special import betaincinv

    if n == 0:
        return Proportion(k, n, math.nan, math.nan, math.nan)
    a = 1.0 - confidence
    p = k / n
    lo = 0.0 if k == 0 else float(betaincinv(k, n - k + 1, a / 2))
    hi = 1.0 if k == n else float(betaincinv(k + 1, n - k, 1 - a / 2))
    return Proportion(k, n, p, min(max(lo, 0.0), p), max(min(hi, 1.0), p))


def error_bars(centre: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Matplotlib's ``yerr`` of points ``centre`` with interval ``[lo, hi]``: shape ``(2, m)``,
    never negative (round-off clipped) and 0 where any of the three is not finite (such a
    point is not drawn)."""
    centre, lo, hi = (np.asarray(v, dtype=float) for v in (centre, lo, hi))
    below, above = centre - lo, hi - centre
    bars = np.vstack([below, above])
    bars[~np.isfinite(bars)] = 0.0
    return np.clip(bars, 0.0, None)


# -- the conditions ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Condition:
    """One row of the table: its ``field`` and ``value`` and the rows of results.csv in it
    (``mask``, shape ``(cases,)`` over :class:`~illusion.sweeps.summary.Results`)."""

    field: str
    value: str
    mask: np.ndarray


def value_text(value: Any) -> str:
    """A grid value as the table writes it: a float shortest (``0.1``, ``2`` for 2.0, ``1e-05``),
    a list as ``[a, b]``, a table as compact JSON, anything else as text."""
    import json

    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        short = f"{value:g}"
        return short if float(short) == value else repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(value_text(v) for v in value) + "]"
    if isinstance(value, dict):
        return json.dumps(value, sort_keys=True, separators=(",", ":"))
    return " ".join(str(value).split())


def is_start(f: Field) -> bool:
    """Whether ``f`` is the robot's start (drawn by the map, not a condition of the grid)."""
    return f.path == "receiver.start" or f.path.startswith("receiver.start.")


def condition_fields(sweep: Sweep) -> tuple[Field, ...]:
    """The grid fields that are conditions: every one but ``run.seed`` (a replicate)."""
    return tuple(f for f in sweep.grid if f.path != SEED_PATH)


def grid_index(sweep: Sweep, case: np.ndarray) -> np.ndarray:
    """The index into each grid field's values of each case id: shape ``(len(grid), cases)``."""
    if not sweep.grid:
        return np.zeros((0, case.size), dtype=np.int64)
    return np.array(np.unravel_index(case // sweep.draws, sweep.grid_shape)).reshape(
        len(sweep.grid), case.size
    )


def quantile_bins(values: np.ndarray, bins: int) -> list[tuple[str, np.ndarray]]:
    """``(label, mask)`` per quantile bin of the finite ``values`` (shape ``(cases,)``).

    The edges are the ``0, 1/bins, ..., 1`` quantiles; equal edges merge (a draw that is
    constant gives one bin ``= v``). Bin ``j`` is ``[edge_j, edge_j+1)``, the last closed.
    Non-finite values are in no bin.
    """
    finite = np.isfinite(values)
    if not finite.any():
        return []
    edges = np.unique(np.quantile(values[finite], np.linspace(0.0, 1.0, bins + 1)))
    if edges.size == 1:
        return [(f"= {edges[0]:.6g}", finite.copy())]
    where = np.searchsorted(edges[1:-1], np.where(finite, values, edges[0]), side="right")
    out = []
    for j in range(edges.size - 1):
        close = "]" if j == edges.size - 2 else ")"
        out.append((f"[{edges[j]:.6g}, {edges[j + 1]:.6g}{close}", finite & (where == j)))
    return out


def conditions(results: Results, sweep: Sweep, bins: int = DEFAULT_BINS) -> list[Condition]:
    """The table's rows, in order (module docstring), over the rows of ``results``."""
    check_bins(bins)
    n = len(results)
    out = [Condition(ALL, ALL, np.ones(n, dtype=bool))]
    index = grid_index(sweep, results.case)
    paths = [g.path for g in sweep.grid]
    studied = [f for f in condition_fields(sweep) if not is_start(f)]
    for f in studied:
        k = paths.index(f.path)
        for j, value in enumerate(f.values):
            out.append(Condition(f.path, value_text(value), index[k] == j))
    for f in sweep.random:
        if f.path == SEED_PATH:  # a replicate, drawn or listed
            continue
        for column in f.columns:
            values = results.fields.get(column)
            if values is None:
                continue
            bins_ = quantile_bins(values, bins)
            out.extend(Condition(column, label, mask) for label, mask in bins_)
    if len(studied) >= 2:
        ks = [paths.index(f.path) for f in studied]
        for point in np.ndindex(*(len(f.values) for f in studied)):
            mask = np.all(index[ks] == np.array(point)[:, None], axis=0)
            value = "|".join(
                f"{f.path}={value_text(f.values[j])}" for f, j in zip(studied, point, strict=True)
            )
            out.append(Condition(GRID, value, mask))
    return out


def check_bins(bins: Any) -> None:
    """Refuse ``--bins`` that is not a whole number within 1 .. :data:`MAX_BINS`."""
    if isinstance(bins, bool) or not isinstance(bins, int) or not 1 <= bins <= MAX_BINS:
        raise UsageError(f"must be a whole number within 1..{MAX_BINS}, got {bins!r}", "--bins")


# -- the numbers ------------------------------------------------------------------------------


def stages_tested(results: Results, name: str) -> np.ndarray:
    """The stages detector ``name`` had a statistic for, per row (0 for a row that failed).

    The ``detectors.NAME.tested`` column of results.csv, when there is one. Without it, a
    run's ``alarm_rate`` is its alarms over those stages: with an alarm the stages are
    ``alarms / alarm_rate`` (rounded: the quotient of two integers); an empty rate is no
    stage tested; a rate of 0 without alarms leaves them to ``stages`` (a detector has a
    statistic at every stage of a run, the first stage's being its initial I-state with no
    innovation, so ``stages`` of them; the one exception, a run without an alarm that ended
    ``numerical`` on a statistic that is not finite, is counted one stage too many).
    """
    columns = results.detectors.get(name, {})
    ran = ~results.failed
    if "tested" in columns:
        tested = np.nan_to_num(columns["tested"], nan=0.0, posinf=0.0)
        return np.where(ran, np.maximum(tested, 0.0), 0.0).astype(np.int64)
    n = len(results)
    alarms = np.nan_to_num(columns.get("alarms", np.zeros(n)), nan=0.0, posinf=0.0)
    rate = columns.get("alarm_rate", np.full(n, np.nan))
    stages = np.nan_to_num(results.stages, nan=0.0, posinf=0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        from_rate = np.rint(alarms / rate)
    tested = np.where(
        ~np.isfinite(rate),
        0.0,
        np.where((alarms > 0) & (rate > 0) & np.isfinite(from_rate), from_rate, stages),
    )
    return np.where(ran, np.maximum(tested, 0.0), 0.0).astype(np.int64)


def alarms_of(results: Results, name: str) -> np.ndarray:
    """Detector ``name``'s alarms per row (0 where empty or not a count)."""
    alarms = results.detectors.get(name, {}).get("alarms", np.zeros(len(results)))
    alarms = np.nan_to_num(alarms, nan=0.0, posinf=0.0, neginf=0.0)
    return np.where(results.failed, 0.0, np.maximum(alarms, 0.0)).astype(np.int64)


def _quartiles(values: np.ndarray) -> tuple[float, float, float]:
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return math.nan, math.nan, math.nan
    q1, median, q3 = np.percentile(finite, [25, 50, 75])
    return float(median), float(q1), float(q3)


def table(
    results: Results, sweep: Sweep, bins: int = DEFAULT_BINS, radius: float | None = None
) -> list[dict[str, Any]]:
    """The per-condition table: one ``{column: value}`` per row (:func:`columns`), NaN for
    an empty denominator. ``radius`` of "producer goal reached" where results.csv has no
    ``producer_goal_reached`` column (default the sweep's ``goal_radius``)."""
    radius = sweep.goal_radius if radius is None else radius
    names = list(sweep.detector_names) or list(results.detectors)
    ran = ~results.failed
    success = results.success(radius) & ran
    alarms = {name: alarms_of(results, name) for name in names}
    tested = {name: stages_tested(results, name) for name in names}
    silent = np.ones(len(results), dtype=bool)
    for counts in alarms.values():
        silent &= counts == 0
    rows = []
    for c in conditions(results, sweep, bins):
        m = c.mask
        n_ran = int((m & ran).sum())
        won = clopper_pearson(int((m & success).sum()), n_ran)
        quiet = clopper_pearson(int((m & success & silent).sum()), n_ran)
        median, q1, q3 = _quartiles(results.producer_goal_error[m & ran])
        row: dict[str, Any] = {
            "field": c.field,
            "value": c.value,
            "cases": int(m.sum()),
            "terminated": int((m & ran & results.terminated).sum()),
            "success": won.p,
            "success_lo": won.lo,
            "success_hi": won.hi,
            "producer_goal_error_median": median,
            "producer_goal_error_q1": q1,
            "producer_goal_error_q3": q3,
        }
        for name in names:
            a = alarms[name][m & ran]
            rate = clopper_pearson(int(a.sum()), int(tested[name][m & ran].sum()))
            prefix = f"detectors.{name}."
            row[prefix + "alarm_rate"] = rate.p
            row[prefix + "alarm_rate_lo"] = rate.lo
            row[prefix + "alarm_rate_hi"] = rate.hi
            row[prefix + "runs_alarmed"] = (
                int(np.count_nonzero(a > 0)) / n_ran if n_ran else math.nan
            )
        row.update(
            ran=n_ran,
            failed=int((m & results.failed).sum()),
            successes=won.k,
            success_unalarmed=quiet.p,
            success_unalarmed_lo=quiet.lo,
            success_unalarmed_hi=quiet.hi,
        )
        rows.append(row)
    return rows


def detector_names(rows: list[dict[str, Any]]) -> list[str]:
    """The detectors of a table's rows, in column order."""
    suffix = "." + DETECTOR_KEYS[0]
    names = []
    for key in rows[0] if rows else ():
        if key.startswith("detectors.") and key.endswith(suffix):
            names.append(key[len("detectors.") : -len(suffix)])
    return names


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return str(value)


def to_csv(rows: list[dict[str, Any]], detectors: Sequence[str]) -> str:
    """by.csv's text: the header (:func:`columns`), one line per row, floats exact (``repr``),
    empty for NaN."""
    header = columns(detectors)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow([_cell(row.get(k, math.nan)) for k in header])
    return buf.getvalue()


def write_by(rows: list[dict[str, Any]], detectors: Sequence[str], path: str | Path) -> Path:
    """Write by.csv to ``path``, atomically (:func:`illusion.io.atomic_open`)."""
    from illusion.io import atomic_open

    path = Path(path)
    with atomic_open(path, "w", encoding="utf-8", newline="") as handle:
        handle.write(to_csv(rows, detectors))
    return path


# -- the console ------------------------------------------------------------------------------

#: Most rows printed; the rest are in by.csv (``illusion summary DIR --by FIELD`` picks some).
MAX_PRINTED_ROWS = 40
#: Widest ``field`` and ``value`` printed (longer text is cut with ``...``).
MAX_NAME = 30
MAX_VALUE = 28


def _cut(text: str, limit: int) -> str:
    from illusion.errors import one_line

    text = one_line(text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _num(x: float, digits: int = 3) -> str:
    if not isinstance(x, int | float) or not math.isfinite(x):
        return "-"
    return f"{x:.{digits}g}"


def _share(p: float, lo: float, hi: float) -> str:
    if not math.isfinite(p):
        return "-"
    return f"{p:.2f} [{lo:.2f}, {hi:.2f}]"


def _rate(p: float, lo: float, hi: float) -> str:
    if not math.isfinite(p):
        return "-"
    return f"{p:.2g} [{lo:.2g}, {hi:.2g}]"


def _short_point(row: dict[str, Any]) -> str:
    """A row's value for the console: a grid point's fields by the last part of their paths
    (``gain=0.3|max_stages=20``) where those are distinct; any other value as is."""
    value = str(row["value"])
    if row["field"] != GRID:
        return value
    parts = [part.partition("=") for part in value.split("|")]
    short = [path.rpartition(".")[2] for path, _, _ in parts]
    if len(set(short)) < len(short):
        return value
    return "|".join(f"{name}={v}" for name, (_, _, v) in zip(short, parts, strict=True))


def _printed_columns(detectors: Sequence[str]) -> list[tuple[str, Any]]:
    """``(heading, cell of a row)`` of each printed column, in order."""
    out: list[tuple[str, Any]] = [
        ("field", lambda r: _cut(str(r["field"]), MAX_NAME)),
        ("value", lambda r: _cut(_short_point(r), MAX_VALUE)),
        ("cases", lambda r: str(r["cases"]) + (f" ({r['failed']} failed)" if r["failed"] else "")),
        ("success", lambda r: _share(r["success"], r["success_lo"], r["success_hi"])),
    ]
    if detectors:
        out.append(
            (
                "success, no alarm",
                lambda r: _share(
                    r["success_unalarmed"], r["success_unalarmed_lo"], r["success_unalarmed_hi"]
                ),
            )
        )
    out.append(
        (
            "goal error median [q1, q3]",
            lambda r: (
                "-"
                if not math.isfinite(r["producer_goal_error_median"])
                else f"{_num(r['producer_goal_error_median'])} "
                f"[{_num(r['producer_goal_error_q1'])}, {_num(r['producer_goal_error_q3'])}]"
            ),
        )
    )
    for name in detectors:
        p = f"detectors.{name}."
        short = _cut(name, 16)
        out.append(
            (
                f"{short}: alarms/stage",
                lambda r, p=p: _rate(
                    r[p + "alarm_rate"], r[p + "alarm_rate_lo"], r[p + "alarm_rate_hi"]
                ),
            )
        )
        out.append((f"{short}: runs alarmed", lambda r, p=p: _num(r[p + "runs_alarmed"], 2)))
    return out


def format_table(
    rows: list[dict[str, Any]], *, width: int | None = None, max_rows: int = MAX_PRINTED_ROWS
) -> list[str]:
    """The table as lines for the console: a heading saying what the numbers are, then
    aligned columns within ``width`` characters (default: the terminal's, at least 80). A
    table wider than that is printed in blocks of columns, each led by ``field`` and
    ``value``; rows beyond ``max_rows`` are left to by.csv, and a last line says so."""
    import shutil

    if width is None:
        width = max(80, shutil.get_terminal_size((120, 24)).columns)
    heading = (
        f"per condition (run.seed pooled; shares of the runs that ran, {INTERVAL} intervals; "
        "alarms/stage pooled: alarms / stages tested)"
    )
    if not rows:
        return [heading, "  (no rows)"]
    shown = rows[:max_rows]
    cols = _printed_columns(detector_names(rows))
    cells = [[get(r) for _, get in cols] for r in shown]
    widths = [max(len(h), *(len(c[j]) for c in cells)) for j, (h, _) in enumerate(cols)]
    lead = 2  # field, value: repeated in each block
    blocks: list[list[int]] = []
    used = sum(widths[:lead]) + 2 * lead
    block: list[int] = []
    for j in range(lead, len(cols)):
        if block and used + widths[j] + 2 > width:
            blocks.append(block)
            block, used = [], sum(widths[:lead]) + 2 * lead
        block.append(j)
        used += widths[j] + 2
    blocks.append(block)
    lines = [heading]
    for b, block in enumerate(blocks):
        picked = [*range(lead), *block]
        if b:
            lines.append("")
        lines.append("  ".join(cols[j][0].ljust(widths[j]) for j in picked).rstrip())
        for c in cells:
            lines.append("  ".join(c[j].ljust(widths[j]) for j in picked).rstrip())
    if len(rows) > len(shown):
        lines.append(
            f"  ({len(rows) - len(shown)} more rows in by.csv; "
            "`illusion summary DIR --by FIELD` prints one field's)"
        )
    return lines
