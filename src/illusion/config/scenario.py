"""Scenario files (TOML): the schema, validation and loading.

The schema is the one the README's "Scenario files" documents (``[towers]``, ``[receiver]``,
``[producer]``, ``[run]``). Validation is pydantic's, with strict types (a number is a TOML
integer or float, never a string or a boolean) and the checks the mathematics needs on top
(towers in general position, ``K_r != 0``, symmetric positive definite ``Q`` and ``R``,
``Theta`` with ``min <= max``). Every failure becomes one
:class:`~illusion.errors.ScenarioError` naming the file and the dotted field path; what the
user wrote is quoted (:func:`~illusion.errors.quote`).

Sizes and magnitudes are bounded by what the machine (2 cores, 24 GiB) and float64 can do;
each bound is a module constant, named in the message that refuses a value:

* :data:`MAX_TOWERS`, :data:`MAX_STAGES`, :data:`MAX_TRAJECTORY_VALUES`: memory and time.
* :data:`MAX_HORIZON`, :data:`MAX_HORIZON_CONDENSED`: the cost of C-OPT(k, N) per stage;
  :data:`MAX_MPC_STEPS`, :data:`MAX_CONDENSED_STEPS`: the cost of a whole MPC run.
* :data:`~illusion.world.sensing.MAX_COORDINATE`, :data:`CALIBRATION_RANGE`, :data:`MAX_GAIN`,
  :data:`MAX_WEIGHT`: the derived quantities ``1 + d^2``, ``s_c (1 + d^2)``, ``Co`` stay finite in
  float64.
* :data:`MAX_NESTING`: arrays and tables nested deeper than the schema are refused in one line.

Fields the chosen model does not use (``disturbance`` with the simple receiver, ``horizon``
and ``solver`` with LQR) are not errors -- one base scenario serves sweeps over the model --
but :func:`scenario_from_dict` warns about each (:class:`~illusion.errors.ScenarioWarning`),
:meth:`Scenario.ignored_fields` lists them and :meth:`Scenario.applied_dict` leaves them out.
"""

from __future__ import annotations

import datetime
import difflib
import math
import os
import re
import tomllib
import warnings
from collections.abc import Iterable, Mapping
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, ClassVar

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictBool,
    StrictFloat,
    StrictInt,
    StrictStr,
    ValidationError,
    field_validator,
    model_validator,
)

# The built-in parts declare themselves when their modules load; the schema is composed
# from the registry, so they are loaded here (receivers, producers, laws).
import illusion.detectors
import illusion.producers.paper
import illusion.producers.stealth
import illusion.receivers
import illusion.receivers.kalman
import illusion.receivers.setvalued
import illusion.world.laws  # noqa: F401
from illusion import registry
from illusion.errors import InputError, ScenarioError, ScenarioWarning, quote
from illusion.producers.limits import check_freedom
from illusion.producers.model import (
    MPC_SOLVERS,
    check_controllable,
    weight_matrix,
    weight_pair,
)
from illusion.world.noise import noise_model
from illusion.world.sensing import (
    MAX_COORDINATE,
    PRECISION_FRACTION,
    CalibratedSensor,
    check_general_position,
    law_loses_precision,
)

# --- Bounds (machine: 2 cores, 24 GiB; arithmetic: float64) -------------------------------

#: Most towers. Validation is ``O(n log n)`` (10 ms for 5000 towers); a stage of a run costs
#: ``O(n)`` (about 30 ms at 5000 towers); and with the default ``max_stages = 1000`` the
#: trajectory stays within :data:`MAX_TRAJECTORY_VALUES`.
MAX_TOWERS = 5000

#: Most stages of a run (``run.max_stages``). A stage of the paper's runs costs 2-4 ms, so
#: 1e5 stages take a few minutes at most, and a run keeps a few hundred bytes per stage.
MAX_STAGES = 100_000

#: Most numbers a run's trajectory may hold, ``(max_stages + 1) * (n_towers + 6)`` (positions,
#: I-states and actions, 2 each, and one intensity per tower): 1e7 floats are 80 MB in memory
#: and a few hundred MB of ``trajectory.csv``.
MAX_TRAJECTORY_VALUES = 10_000_000

#: Longest horizon ``N`` for the structured solvers (``auto``, ``riccati``): a stage costs
#: ``O(N)``, about 0.1 ms per step of the horizon (0.1 s per stage at ``N = 1000``), memory
#: ``O(N)``.
MAX_HORIZON = 1000

#: Longest horizon ``N`` for the condensed QP back-ends (``daqp``, ``osqp``, ``cvxopt``): the
#: dense QP has ``2 (N + 1)`` variables, costs ``O(N^3)`` to set up and ``O(N^2)`` to
#: ``O(N^3)`` per stage (at ``N = 100``: cvxopt and OSQP 0.2-0.3 s per stage; at ``N = 1000``
#: DAQP needs 22 s to set up and 2 s per stage). 200 is the longest horizon of the speed
#: benchmark's scaling study, whose reference is cvxopt.
MAX_HORIZON_CONDENSED = 200

#: Most horizon steps of a whole MPC run with a structured solver,
#: ``(horizon + 1) * max_stages``: about 0.1 ms each, so at most about 3 minutes.
MAX_MPC_STEPS = 2_000_000

#: The same for the condensed back-ends, ``(horizon + 1)^2 * max_stages``: a stage costs up to
#: 30 us per ``(N + 1)^2`` (cvxopt, 0.3 s at ``N = 100``), so at most about 20 minutes (the
#: progress bar shows it, Ctrl-C stops it). It admits the longest condensed horizon with the
#: default ``max_stages = 1000``.
MAX_CONDENSED_STEPS = (MAX_HORIZON_CONDENSED + 1) ** 2 * 1000

#: The solvers that solve the condensed QP (bounded by :data:`MAX_HORIZON_CONDENSED`).
CONDENSED_SOLVERS = ("daqp", "osqp", "cvxopt")


#: ``[smallest, largest]`` calibration intensity ``s_c^(i)``: the received intensities
#: ``s_c / (1 + d^2)`` stay normal floats (above ``1e-119``) and ``s_c (1 + d^2)`` and its
#: square stay finite (below ``1e238``).
CALIBRATION_RANGE = (1e-100, 1e100)

#: Largest ``|K_r|``: the controllability matrix ``Co = [B, AB, A^2 B, A^3 B]`` has entries up
#: to ``K_r^3`` (1e18), and the receiver's step ``K_r e`` stays below ``1e16``.
MAX_GAIN = 1e6

#: Largest magnitude of an entry of ``Q`` or ``R``: the stage cost ``z' Q z`` with
#: ``|z| < 1e10`` stays below ``1e120`` and its square finite.
MAX_WEIGHT = 1e100

#: Deepest nesting of arrays and tables (the schema needs 4: ``towers.positions[i][j]``).
MAX_NESTING = 16

#: Longest scenario ``name`` (it titles figures and one-line summaries).
MAX_NAME_LENGTH = 200


# --- Describing what the user wrote --------------------------------------------------------


def describe(value: Any) -> str:
    """What ``value`` is, in TOML's words, quoted: ``a string "0.3"``, ``a boolean true``."""
    if isinstance(value, bool):
        return f"a boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"a string {quote(value)}"
    if isinstance(value, int):
        return f"an integer {_int_text(value)}"
    if isinstance(value, float):
        return f"a number {value!r}"
    if isinstance(value, (list, tuple)):
        n = len(value)
        return f"an array of {n} item{'' if n == 1 else 's'}"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, datetime.datetime):
        return "a date-time"
    if isinstance(value, datetime.date):
        return "a date"
    if isinstance(value, datetime.time):
        return "a time"
    if value is None:
        return "None"
    return f"a Python {quote(type(value).__name__)}"


def _int_text(n: int) -> str:
    """``n`` in digits, or its number of digits when it has more than 30 (Python refuses to
    print integers of more than 4300 digits)."""
    if abs(n) < 10**30:
        return str(n)
    return f"of about {int(abs(n).bit_length() * math.log10(2)) + 1} digits"


def _key(part: Any) -> str:
    """One component of a dotted path: a bare TOML key as is, an index as digits, else quoted."""
    if isinstance(part, int) and not isinstance(part, bool):
        return str(part)
    text = str(part)
    return text if re.fullmatch(r"[A-Za-z0-9_-]+", text) else quote(text)


def _dotted(parts: Iterable[Any]) -> str:
    return ".".join(_key(p) for p in parts)


# --- Field types ---------------------------------------------------------------------------


def _array(value: Any) -> Any:
    """Before validation: an array is a list or a tuple (not a string, a set or a table)."""
    if not isinstance(value, (list, tuple)):
        raise ValueError(f"must be an array, not {describe(value)}")
    return value


def _pair(value: Any) -> Any:
    """Before validation: a point or an interval is an array of exactly 2 numbers."""
    value = _array(value)
    if len(value) != 2:
        raise ValueError(f"expected 2 numbers, got {len(value)}")
    return value


def _plain(value: Any) -> Any:
    """numpy arrays and scalars as Python lists and numbers (the Python API takes them), so
    strict validation sees what a TOML file would give: ``np.bool_`` becomes ``bool`` (and is
    refused where a number is expected, like ``True``), ``np.int64`` ``int``, ``np.float64``
    ``float``. Called after :func:`_check_nesting` (arrays nest at most 64 deep)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_plain(v) for v in value)
    if isinstance(value, (np.ndarray, np.generic)):
        return value.tolist()
    return value


def _coordinate(x: float) -> float:
    if abs(x) > MAX_COORDINATE:
        raise ValueError(
            f"must be within [-{MAX_COORDINATE:g}, {MAX_COORDINATE:g}] so that 1 + d^2 and "
            f"s_c (1 + d^2) stay finite in float64, got {x:g}"
        )
    return x


def _weight_entry(x: float) -> float:
    if abs(x) > MAX_WEIGHT:
        raise ValueError(
            f"must be within [-{MAX_WEIGHT:g}, {MAX_WEIGHT:g}] so that the cost stays finite "
            f"in float64, got {x:g}"
        )
    return x


def _calibration_value(x: float) -> float:
    lo, hi = CALIBRATION_RANGE
    if x <= 0:
        raise ValueError("input should be greater than 0")
    if not lo <= x <= hi:
        raise ValueError(
            f"must be within [{lo:g}, {hi:g}] so that s_c / (1 + d^2) and s_c (1 + d^2) stay "
            f"finite and non-zero in float64, got {x:g}"
        )
    return x


Number = StrictFloat
Coordinate = Annotated[StrictFloat, AfterValidator(_coordinate)]
Vec2 = Annotated[tuple[Coordinate, Coordinate], BeforeValidator(_pair)]
Interval = Annotated[tuple[Coordinate, Coordinate], BeforeValidator(_pair)]
WeightEntry = Annotated[StrictFloat, AfterValidator(_weight_entry)]
WeightRow = Annotated[tuple[WeightEntry, ...], BeforeValidator(_array)]
Weight = Annotated[tuple[WeightEntry, ...] | tuple[WeightRow, ...], BeforeValidator(_array)]


def _max_towers(value: Any) -> Any:
    value = _array(value)
    if len(value) > MAX_TOWERS:
        raise ValueError(
            f"at most {MAX_TOWERS} towers (a stage costs O(n_towers)), got {len(value)}"
        )
    return value


class _FieldError(ValueError):
    """A model-level check that belongs to one field (so the path names it)."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(message)


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=False)


class _PartSection(_Section):
    """A section naming a registered part (``[receiver] model``, ``[producer] policy``).

    Its schema is composed from the registry (:mod:`illusion.registry`): the shared fields
    declared here, plus each registered part's own fields (its ``schema``). The chosen part's
    own fields are validated by its schema into :attr:`options`; another part's are ignored
    (with a :class:`~illusion.errors.ScenarioWarning`); a key no part declares is unknown.
    """

    #: The registry kind and the key naming the part.
    _kind: ClassVar[str] = ""
    _key: ClassVar[str] = ""

    options: dict[str, Any] = Field(default_factory=dict, exclude=True)

    @model_validator(mode="before")
    @classmethod
    def _own_fields(cls, data: Any) -> Any:
        """The named part must be registered (before its own fields are looked at), and the
        registered parts' own fields move to :attr:`options`."""
        if not isinstance(data, dict):
            return data
        if "options" in data:  # the internal name is not a key of the file
            raise _FieldError("options", "unknown key 'options'")
        name = data.get(cls._key, cls.model_fields[cls._key].default)
        if isinstance(name, str) and name not in registry.names(cls._kind):
            near = difflib.get_close_matches(name[:100], registry.names(cls._kind), n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise _FieldError(
                cls._key,
                f"unknown {cls._kind} {quote(name)}, expected one of "
                f"{', '.join(registry.names(cls._kind))}{hint}",
            )
        own = _own_field_names(cls._kind)
        moved = {k: v for k, v in data.items() if k in own and k not in cls.model_fields}
        if not moved:
            return data
        rest = {k: v for k, v in data.items() if k not in moved}
        return {**rest, "options": moved}

    @model_validator(mode="after")
    def _part(self):
        name = getattr(self, self._key)
        part = registry.component(self._kind, name)
        for key, what in part.requires.items():
            if getattr(self, key, None) is None:
                raise _FieldError(key, f"the {name!r} {self._noun()} needs {what}")
        if part.schema is not None:
            given = {k: v for k, v in self.options.items() if k in part.own_fields}
            own = _validate_own(part.schema, given)
            kept = {k: v for k, v in self.options.items() if k not in part.own_fields}
            object.__setattr__(self, "options", {**kept, **own})
        return self

    @classmethod
    def _noun(cls) -> str:
        return {"receiver": "receiver model", "producer": "policy"}.get(cls._kind, cls._kind)

    def part(self) -> registry.Component:
        """The registered part this section names."""
        return registry.component(self._kind, getattr(self, self._key))

    def not_applying(self) -> list[tuple[str, str]]:
        """``(field, why)`` of the shared optional fields and the other parts' own fields that
        the chosen part does not use."""
        part, kind = self.part(), self._kind
        users: dict[str, list[str]] = {}
        for other in registry.components(kind):
            for f in (*other.uses, *other.own_fields):
                users.setdefault(f, []).append(other.name)
        out = []
        for f, names in users.items():
            if f in part.uses or f in part.own_fields:
                continue
            what = _DOES_NOT.get(f, f"does not use {f!r}")
            only = names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"
            noun = "receiver" if kind == "receiver" else "policy"
            out.append((f, f"ignored: the {part.name!r} {noun} {what} ({only} only)"))
        return out


def _validate_own(schema: type[BaseModel], given: dict[str, Any]) -> dict[str, Any]:
    """A part's own fields validated by its schema, as strictly as the shared ones: types not
    converted (``radius = "2"`` is refused), numbers finite."""
    for key, value in given.items():
        bad = _first_not_finite(value)
        if bad is not None:
            raise _FieldError(_dotted([key, *bad]), "must be a finite number (not NaN or infinite)")
    try:
        return schema.model_validate(given, strict=True).model_dump(mode="json")
    except ValidationError as exc:
        err = _first_error(exc)
        raise _FieldError(err.path, err.message) from None


def _first_not_finite(value: Any) -> list[Any] | None:
    """The index path of the first NaN or infinite number in ``value``, or ``None``."""
    if isinstance(value, float):
        return None if math.isfinite(value) else []
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            inner = _first_not_finite(v)
            if inner is not None:
                return [i, *inner]
    if isinstance(value, dict):
        for k, v in value.items():
            inner = _first_not_finite(v)
            if inner is not None:
                return [k, *inner]
    return None


#: How a part that does not use a shared field says so (``ignored: the 'lqr' policy ...``).
_DOES_NOT = {
    "disturbance": "has no gate Theta",
    "horizon": "has no horizon",
    "solver": "solves no QP",
    "noise": "models no noise",
    "reference": "tracks no reference",
}


class Towers(_Section):
    """``[towers]``: positions ``t^(i)`` and calibration intensities ``s_c^(i)``."""

    positions: Annotated[tuple[Vec2, ...], BeforeValidator(_max_towers)] = Field(
        description=f"t^(i), 3 to {MAX_TOWERS}, in general position"
    )
    calibration: (
        Annotated[
            tuple[Annotated[StrictFloat, AfterValidator(_calibration_value)], ...],
            BeforeValidator(_max_towers),
        ]
        | None
    ) = Field(default=None, description="s_c^(i) > 0, one per tower; 1.0 each by default")

    @field_validator("positions")
    @classmethod
    def _general_position(cls, positions: tuple[tuple[float, float], ...]):
        try:
            check_general_position(np.array(positions, dtype=float).reshape(-1, 2), path="")
        except InputError as exc:
            raise ValueError(exc.message) from None
        return positions

    @model_validator(mode="after")
    def _calibration(self) -> Towers:
        if self.calibration is None:
            object.__setattr__(self, "calibration", (1.0,) * len(self.positions))
        elif len(self.calibration) != len(self.positions):
            raise _FieldError(
                "calibration",
                f"expected {len(self.positions)} numbers (one per tower), "
                f"got {len(self.calibration)}",
            )
        return self


class ReceiverSection(_PartSection):
    """``[receiver]``: the receiver model, ``K_r``, ``x_G^r``, ``omega^r_1`` and ``Theta``.

    ``model`` names a registered receiver (:func:`illusion.registry.names` ``("receiver")``);
    ``law`` the receiver's own model of the signal law (default: the world's).
    """

    _kind: ClassVar[str] = "receiver"
    _key: ClassVar[str] = "model"

    model: StrictStr = "simple"
    gain: Number = Field(description=f"K_r, scalar, non-zero, |K_r| <= {MAX_GAIN:g}")
    goal: Vec2 = Field(description="x_G^r")
    start: Vec2 = Field(description="omega^r_1 = iota^r_1")
    disturbance: Annotated[tuple[Interval, Interval], BeforeValidator(_array)] | None = Field(
        default=None, description="Theta, [min, max] per axis; advanced and motion-aware only"
    )

    @field_validator("gain")
    @classmethod
    def _gain(cls, gain: float) -> float:
        if abs(gain) > MAX_GAIN:
            raise ValueError(
                f"|K_r| must be at most {MAX_GAIN:g} so that Co = [B, AB, A^2 B, A^3 B] "
                f"(entries up to K_r^3) stays meaningful in float64, got {gain:g}"
            )
        try:
            check_controllable(gain)
        except InputError as exc:
            raise ValueError(exc.message) from None
        return gain

    @field_validator("disturbance")
    @classmethod
    def _theta(cls, theta):
        if theta is not None:
            for axis, (lo, hi) in enumerate(theta):
                if lo > hi:
                    raise ValueError(f"axis {axis}: min {lo:g} > max {hi:g}")
        return theta

    law: StrictStr | None = Field(
        default=None, description="the receiver's model of the signal law; default: the world's"
    )
    exponent: Number | None = Field(
        default=None, gt=0, le=10, description="its log-distance exponent; default: the world's"
    )
    reference_distance: Number | None = Field(
        default=None,
        gt=0,
        le=MAX_COORDINATE,
        description="its log-distance d0; default: the world's",
    )
    noise: NoiseTable = Field(
        default=None, description="the receiver's model of the noise; default: the world's"
    )

    @field_validator("law")
    @classmethod
    def _law(cls, law: str | None) -> str | None:
        return law if law is None else _registered_law(law)

    @field_validator("exponent", "reference_distance")
    @classmethod
    def _resolvable(cls, value: float | None, info) -> float | None:
        if info.data.get("law") not in (None, "log-distance"):
            return value  # not this law's field: said by the section's own check
        return _law_parameter(info.field_name, value)


class LimitsTable(_Section):
    """``[producer] limits``: what the transmitters can do, in units of the towers' TRUE
    calibration ``s_c`` (``[world] calibration``): ``min s_c <= s_k <= max s_c`` and
    ``|s_(k+1) - s_k| <= rate s_c`` per tower and stage. The towers start at ``s_c``, so
    ``min <= 1 <= max``."""

    min: Number = Field(default=0.0, ge=0, le=1, description="lowest source, x s_c (0: none)")
    max: Number | None = Field(
        default=None, ge=1, le=1e12, description="highest source, x s_c (none: unbounded)"
    )
    rate: Number | None = Field(
        default=None, gt=0, le=1e12, description="largest change per stage, x s_c (none: any)"
    )

    @model_validator(mode="after")
    def _some(self) -> LimitsTable:
        if self.min == 0 and self.max is None and self.rate is None:
            raise ValueError("give at least one of min > 0, max or rate")
        return self


#: The producer's observation models (``[producer] observation.kind``).
OBSERVATION_KINDS = ("omniscient", "noisy")


class ObservationTable(_Section):
    """``[producer] observation``: what the producer sees. ``omniscient`` (the paper's): the
    universe and the receiver's state. ``noisy``: the robot's true position plus Gaussian
    noise of ``sigma`` per axis, and nothing of the receiver's state; it models the robot's
    motion noise as ``motion_noise`` (default: the receiver's ``process_noise``)."""

    kind: StrictStr = "omniscient"
    sigma: Number | None = Field(
        default=None, gt=0, le=MAX_COORDINATE, description="noisy: std per axis of its sight"
    )
    motion_noise: Number | None = Field(
        default=None, ge=0, le=MAX_COORDINATE, description="noisy: its model of w's std"
    )

    @model_validator(mode="after")
    def _kind_fields(self) -> ObservationTable:
        if self.kind not in OBSERVATION_KINDS:
            near = difflib.get_close_matches(self.kind[:100], OBSERVATION_KINDS, n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise _FieldError(
                "kind",
                f"unknown observation {quote(self.kind)}, expected one of "
                f"{', '.join(OBSERVATION_KINDS)}{hint}",
            )
        if self.kind == "noisy" and self.sigma is None:
            raise _FieldError("sigma", "a 'noisy' observation needs sigma (its std per axis)")
        if self.kind == "omniscient":
            for key in ("sigma", "motion_noise"):
                if getattr(self, key) is not None:
                    raise _FieldError(key, "only a 'noisy' observation has " + repr(key))
        return self


#: The receiver models whose readings the producer makes by the receiver's own map (a
#: filter's least-NIS reading, not eq. Istate_to_intensity): limits are not planned for them.
OWN_READINGS = ("kalman",)

#: The policies that keep ``[producer] limits``.
LIMITED_POLICIES = ("mpc", "none")


class ProducerSection(_PartSection):
    """``[producer]``: the policy, ``x_G^p``, the weights ``Q, R`` and the MPC settings.

    ``policy`` names a registered producer policy (:func:`illusion.registry.names`
    ``("producer")``).
    """

    _kind: ClassVar[str] = "producer"
    _key: ClassVar[str] = "policy"

    policy: StrictStr = "lqr"
    goal: Vec2 = Field(default=(0.0, 0.0), description="x_G^p, any point")
    Q: Weight = Field(default=(1.0, 1.0, 1.0, 1.0), description="4 diagonal numbers or 4x4, SPD")
    R: Weight = Field(default=(1.0, 1.0), description="2 diagonal numbers or 2x2, SPD")
    horizon: StrictInt = Field(
        default=10,
        ge=0,
        description=f"mpc: N of C-OPT(k, N), at most {MAX_HORIZON} "
        f"({MAX_HORIZON_CONDENSED} with {', '.join(CONDENSED_SOLVERS)})",
    )
    solver: StrictStr = Field(default="auto", description="mpc: the QP back-end")
    reference: Annotated[tuple[Vec2, ...], BeforeValidator(_array)] | None = Field(
        default=None,
        description="lqr, mpc: a path for the TRUE position, reference[k-1] the target of "
        "omega^r_k (the first is the start, the last repeats and is the goal)",
    )

    limits: LimitsTable | None = Field(
        default=None,
        description="mpc: {min, max, rate} x the towers' true calibration (not with lqr)",
    )
    observation: ObservationTable | None = Field(
        default=None,
        description="{kind = 'omniscient'} (default) | {kind = 'noisy', sigma}",
    )

    @field_validator("reference")
    @classmethod
    def _reference(cls, reference):
        if reference is not None and not 1 <= len(reference) <= MAX_STAGES + 1:
            raise ValueError(f"expected 1 to {MAX_STAGES + 1} points, got {len(reference)}")
        return reference

    @field_validator("solver")
    @classmethod
    def _solver(cls, solver: str) -> str:
        if solver not in MPC_SOLVERS:
            near = difflib.get_close_matches(solver[:100], MPC_SOLVERS, n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise ValueError(
                f"unknown solver {quote(solver)}, expected one of {', '.join(MPC_SOLVERS)}{hint}"
            )
        return solver

    @field_validator("Q", "R", mode="before")
    @classmethod
    def _weight_length(cls, value: Any, info) -> Any:
        # Refuse a long array before its items are validated one by one.
        n = 4 if info.field_name == "Q" else 2
        if isinstance(value, (list, tuple)) and len(value) > n:
            raise ValueError(
                f"expected {n} numbers (the diagonal) or a {n}x{n} matrix, got {len(value)} items"
            )
        return value

    @field_validator("Q")
    @classmethod
    def _q(cls, Q):
        return _spd(Q, 4)

    @field_validator("R")
    @classmethod
    def _r(cls, R):
        return _spd(R, 2)

    @model_validator(mode="after")
    def _limits_apply(self) -> ProducerSection:
        """Limits need a producer that plans its intensities (``mpc``; ``none`` transmits the
        calibration, within any limits); the LQR law and the stealth producer cannot honour
        them, so they are refused rather than ignored. The ``mpc`` producer needs room to
        steer within them (:func:`illusion.producers.limits.check_freedom`)."""
        if self.limits is not None and self.policy not in LIMITED_POLICIES:
            why = {
                "lqr": "the LQR law -K_p z has no constraints: it cannot honour transmitter "
                "limits (use policy 'mpc')",
            }.get(self.policy, f"the {self.policy!r} policy does not honour transmitter limits")
            raise _FieldError("limits", f"{why}; limits are kept by {', '.join(LIMITED_POLICIES)}")
        if self.limits is not None and self.policy == "mpc":  # it plans: it needs room
            lim = self.limits
            try:
                check_freedom(lim.min, lim.max, lim.rate)
            except InputError as exc:
                raise _FieldError(f"limits.{exc.path}", exc.message) from None
        if self.limits is not None and self.policy == "mpc" and self.solver == "riccati":
            raise _FieldError(
                "solver",
                "transmitter limits add rows to a condensed QP: use 'auto' (DAQP), 'daqp', "
                "'osqp' or 'cvxopt', not 'riccati'",
            )
        return self

    @model_validator(mode="after")
    def _weights_together(self) -> ProducerSection:
        """``diag(Q, R)``'s condition number, by the producer's own rule (:func:`weight_pair`)."""
        try:
            weight_pair(self.Q, self.R)
        except InputError as exc:
            raise _FieldError(exc.path, exc.message) from None
        return self


def _spd(value, n: int):
    """Symmetric positive definite, by the producer's own rule (:func:`weight_matrix`)."""
    if value and isinstance(value[0], tuple) and len({len(row) for row in value}) > 1:
        lengths = ", ".join(str(len(row)) for row in value[:8])
        raise ValueError(
            f"expected {n} numbers (the diagonal) or a {n}x{n} matrix, got rows of "
            f"{lengths}{', ...' if len(value) > 8 else ''} numbers"
        )
    try:
        weight_matrix(value, n, "")
    except InputError as exc:
        raise ValueError(exc.message) from None
    return value


class RunSection(_Section):
    """``[run]``: termination ``||e_k|| < tolerance``, a stage budget and the goal radius.

    ``goal_radius`` decides ``producer_goal_reached``: ``||omega^r - x_G^p|| < goal_radius``.
    """

    tolerance: Number = Field(default=0.005, gt=0)
    max_stages: StrictInt = Field(default=1000, ge=1)
    goal_radius: Number = Field(
        default=0.01, gt=0, description="producer_goal_reached: ||omega^r - x_G^p|| < goal_radius"
    )
    seed: StrictInt = Field(
        default=0, ge=0, lt=2**63, description="the run's one seed; a stream per source of noise"
    )
    stop_on_alarm: StrictBool = Field(
        default=False, description="a detector's alarm ends the run with outcome 'detected'"
    )

    @field_validator("max_stages")
    @classmethod
    def _max_stages(cls, max_stages: int) -> int:
        if max_stages > MAX_STAGES:
            raise ValueError(f"at most {MAX_STAGES}, got {_int_text(max_stages)}")
        return max_stages


def _noise_table(value: Any) -> Any:
    """A ``noise`` table ``{kind = ..., ...}`` checked by the noise model's own rule
    (:func:`illusion.world.noise.noise_model`), kept as its normalised table."""
    if value is None:
        return None
    if not isinstance(value, dict):
        raise ValueError(f"must be a table {{kind = ...}}, not {describe(value)}")
    for key, v in value.items():
        if key != "kind" and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise _FieldError(key, f"must be a number, not {describe(v)}")
    kind = value.get("kind")
    if not isinstance(kind, str):
        raise _FieldError("kind", f"missing or not a name: {describe(kind)}")
    try:
        return noise_model(
            {k: (v if k == "kind" else float(v)) for k, v in value.items()}
        ).describe()
    except InputError as exc:
        raise _FieldError(exc.path, exc.message) from None


NoiseTable = Annotated[dict[str, Any] | None, BeforeValidator(_noise_table)]


def _law_fields_apply(section: Any, law: str | None) -> None:
    """``exponent`` and ``reference_distance`` belong to the log-distance law only."""
    for key in ("exponent", "reference_distance"):
        if getattr(section, key) is not None and law != "log-distance":
            raise _FieldError(
                key, f"only the 'log-distance' law has {key!r} (this section's law is {law!r})"
            )


def _law_parameter(key: str, value: float | None) -> float | None:
    """A log-distance ``exponent`` or ``reference_distance`` with which float64 keeps a digit
    of every distance (:func:`illusion.world.sensing.law_loses_precision`, the run's own
    rule): an exponent below about 7.1e-12 amplifies a reading's round-off ``2 / n``-fold
    past 1e-3 of each distance, a ``d0`` below 1.49e-154 has no normal ``d0^2``."""
    if value is None:
        return value
    from illusion.world.laws import LogDistanceLaw

    why = law_loses_precision(LogDistanceLaw(**{key: value}))
    if why is not None:
        raise ValueError(why)
    return value


def _registered_law(law: str) -> str:
    if law not in registry.names("law"):
        raise ValueError(
            f"unknown law {quote(law)}, expected one of {', '.join(registry.names('law'))}"
        )
    return law


class WorldSection(_Section):
    """``[world]``: the truth, where it differs from what the receiver believes.

    ``law`` names a registered signal law (the paper's ``"calibrated"`` by default);
    ``calibration`` the towers' true ``s_c`` (default: ``[towers] calibration``, the
    receiver's belief).
    """

    law: StrictStr = Field(default="calibrated", description="the signal law the towers follow")
    exponent: Number | None = Field(
        default=None, gt=0, le=10, description="log-distance: the path-loss exponent n (2)"
    )
    reference_distance: Number | None = Field(
        default=None, gt=0, le=MAX_COORDINATE, description="log-distance: d0 (1)"
    )
    calibration: tuple[Annotated[StrictFloat, AfterValidator(_calibration_value)], ...] | None = (
        Field(default=None, description="the towers' true s_c; default: [towers] calibration")
    )
    noise: NoiseTable = Field(
        default=None,
        description="{kind = 'log-normal', sigma_db} | {kind = 'gaussian', sigma} | "
        "{kind = 'bounded', bound} | {kind = 'none'} (default)",
    )
    motion_noise: Number = Field(
        default=0.0, ge=0, le=MAX_COORDINATE, description="std per axis of w: omega += u^r + w"
    )

    @field_validator("law")
    @classmethod
    def _law(cls, law: str) -> str:
        return _registered_law(law)

    @field_validator("exponent", "reference_distance")
    @classmethod
    def _resolvable(cls, value: float | None, info) -> float | None:
        if info.data.get("law") not in (None, "log-distance"):
            return value  # not this law's field: said by the section's own check
        return _law_parameter(info.field_name, value)

    @model_validator(mode="after")
    def _law_fields(self) -> WorldSection:
        _law_fields_apply(self, self.law)
        return self


class DetectorSection(_Section):
    """One ``[[detectors]]`` table: a receiver-side test of a registered kind.

    ``name`` defaults to ``kind``; the kind's own fields (``window``, ...) are validated by
    its schema into :attr:`options`.
    """

    model_config = ConfigDict(extra="allow", frozen=True, allow_inf_nan=False, strict=False)

    kind: StrictStr
    name: StrictStr | None = None
    false_alarm: Number | None = Field(default=None, gt=0, lt=1)

    @model_validator(mode="after")
    def _kind(self) -> DetectorSection:
        if self.kind not in registry.names("detector"):
            known = ", ".join(registry.names("detector")) or "none registered"
            raise _FieldError("kind", f"unknown detector kind {quote(self.kind)} ({known})")
        if self.name is None:
            object.__setattr__(self, "name", self.kind)
        if not self.name.strip() or not self.name.isprintable():
            raise _FieldError("name", "must be a non-empty name of printable characters")
        part = registry.component("detector", self.kind)
        for key, what in part.requires.items():
            if getattr(self, key, None) is None:
                raise _FieldError(key, f"the {self.kind!r} detector needs {what}")
        extra = dict(self.__pydantic_extra__ or {})
        unknown = [k for k in extra if k not in part.own_fields]
        if unknown:
            raise _FieldError(
                unknown[0], f"unknown key {unknown[0]!r} for a {self.kind!r} detector"
            )
        if part.schema is not None:
            object.__setattr__(self, "__pydantic_extra__", _validate_own(part.schema, extra))
        return self

    @property
    def options(self) -> dict[str, Any]:
        """The kind's own fields, validated."""
        return dict(self.__pydantic_extra__ or {})


class Scenario(_Section):
    """A whole scenario file. Build one with :func:`load_scenario` or :func:`scenario_from_dict`.

    Nested arrays are tuples: a validated scenario cannot be changed behind its back.
    """

    name: StrictStr = "scenario"
    towers: Towers
    receiver: ReceiverSection
    producer: ProducerSection = Field(default_factory=ProducerSection)
    run: RunSection = RunSection()
    world: WorldSection = WorldSection()
    detectors: tuple[DetectorSection, ...] = ()

    @field_validator("name")
    @classmethod
    def _name(cls, name: str) -> str:
        if not name.strip():
            raise ValueError("must not be empty (it names the run and its output)")
        if len(name) > MAX_NAME_LENGTH:
            raise ValueError(f"at most {MAX_NAME_LENGTH} characters, got {len(name)}")
        if not name.isprintable():
            raise ValueError(f"must not contain control characters, got {quote(name)}")
        return name

    @model_validator(mode="after")
    def _resolvable_tolerance(self) -> Scenario:
        """``run.tolerance`` must be resolvable by the trilateration's float64 round-off: at
        least :meth:`~illusion.world.sensing.CalibratedSensor.error_floor` over
        :data:`~illusion.world.sensing.PRECISION_FRACTION` (else the first stage stops the run)."""
        towers = np.array(self.towers.positions, dtype=float)
        calibration = np.array(self.towers.calibration, dtype=float)
        floor = CalibratedSensor(towers, calibration).error_floor() / PRECISION_FRACTION
        if not self.run.tolerance >= floor:
            raise _FieldError(
                "run.tolerance",
                f"{self.run.tolerance:g} is below what float64 resolves in this scene: the "
                f"trilateration's round-off is at least {floor * PRECISION_FRACTION:.3g} "
                f"(towers {float(np.max(np.abs(towers))):.3g} from the origin), and the "
                f"tolerance must be at least {1 / PRECISION_FRACTION:g} x that, {floor:.3g}",
            )
        return self

    @model_validator(mode="after")
    def _sections_agree(self) -> Scenario:
        """``[world] calibration`` has one number per tower; detectors have distinct names."""
        n = len(self.towers.positions)
        rx_law = self.receiver.law or self.world.law
        try:
            _law_fields_apply(self.receiver, rx_law)
        except _FieldError as exc:
            raise _FieldError(f"receiver.{exc.field}", str(exc)) from None
        if self.world.calibration is not None and len(self.world.calibration) != n:
            raise _FieldError(
                "world.calibration",
                f"expected {n} numbers (one per tower), got {len(self.world.calibration)}",
            )
        seen: dict[str, int] = {}
        for i, d in enumerate(self.detectors):
            if d.name in seen:
                raise _FieldError(
                    f"detectors.{i}.name",
                    f"{d.name!r} is also the name of detectors.{seen[d.name]} (names tell "
                    "their records apart: give each its own `name`)",
                )
            seen[d.name] = i
        return self

    @model_validator(mode="after")
    def _limits_fit(self) -> Scenario:
        """Transmitter limits are planned through eq. (Istate_to_intensity), the paper's
        receivers' intensity map; a filter receiver makes its readings otherwise."""
        px = self.producer
        if px.limits is not None and px.policy == "mpc" and self.receiver.model in OWN_READINGS:
            raise _FieldError(
                "producer.limits",
                f"transmitter limits are planned for the paper's receivers (point I-states); "
                f"the {self.receiver.model!r} receiver has its own intensity map",
            )
        return self

    @model_validator(mode="after")
    def _sight_fits(self) -> Scenario:
        """A producer that sees the robot through noise estimates a filter's belief: it faces
        a ``kalman`` receiver (against the paper's exact receivers any error in the position
        it assumes breaks the circles)."""
        seen = self.producer.observation
        if seen is None or seen.kind != "noisy" or self.producer.policy == "none":
            return self
        if self.receiver.model != "kalman":
            raise _FieldError(
                "producer.observation",
                f"a producer that sees the robot through noise estimates a filter's belief; "
                f"the {self.receiver.model!r} receiver has none, and against the paper's exact "
                "receivers any error in the position it assumes breaks the circles (use "
                "receiver model 'kalman')",
            )
        return self

    @model_validator(mode="after")
    def _reference_fits(self) -> Scenario:
        """A reference starts at ``receiver.start`` and ends at the producer's goal (which it
        sets when the goal is not given)."""
        px = self.producer
        if px.reference is None:
            return self
        first, last = px.reference[0], px.reference[-1]
        start = self.receiver.start
        scale = 1.0 + max(abs(v) for v in (*first, *start))
        if max(abs(a - b) for a, b in zip(first, start, strict=True)) > 1e-9 * scale:
            raise _FieldError(
                "producer.reference.0",
                f"the path starts where the robot does, receiver.start = {list(start)}, got "
                f"{list(first)}",
            )
        if "goal" in px.model_fields_set and tuple(px.goal) != tuple(last):
            raise _FieldError(
                "producer.goal",
                f"with a reference the producer's goal is its last point {list(last)}, got "
                f"{list(px.goal)} (leave goal out)",
            )
        object.__setattr__(px, "goal", tuple(last))
        return self

    @model_validator(mode="after")
    def _sizes(self) -> Scenario:
        px, stages = self.producer, self.run.max_stages
        condensed = px.policy == "mpc" and px.solver in CONDENSED_SOLVERS
        if condensed and px.horizon > MAX_HORIZON_CONDENSED:
            raise _FieldError(
                "producer.horizon",
                f"at most {MAX_HORIZON_CONDENSED} with solver {px.solver!r} (a dense QP of "
                f"2 (N + 1) variables, O(N^3) to set up; 'auto' allows {MAX_HORIZON}), "
                f"got {_int_text(px.horizon)}",
            )
        if px.horizon > MAX_HORIZON:
            raise _FieldError(
                "producer.horizon",
                f"at most {MAX_HORIZON} (each stage's C-OPT(k, N) costs O(N)), "
                f"got {_int_text(px.horizon)}",
            )
        if condensed and (px.horizon + 1) ** 2 * stages > MAX_CONDENSED_STEPS:
            limit = math.isqrt(MAX_CONDENSED_STEPS // stages) - 1
            raise _FieldError(
                "producer.horizon",
                f"at most {limit} with solver {px.solver!r} and max_stages = {stages} "
                f"((horizon + 1)^2 x max_stages <= {MAX_CONDENSED_STEPS:.0e}, minutes of "
                f"solving), got {px.horizon}",
            )
        if px.policy == "mpc" and (px.horizon + 1) * stages > MAX_MPC_STEPS:
            limit = MAX_MPC_STEPS // stages - 1
            raise _FieldError(
                "producer.horizon",
                f"at most {limit} with max_stages = {stages} ((horizon + 1) x max_stages "
                f"<= {MAX_MPC_STEPS:.0e}, minutes of solving), got {px.horizon}",
            )
        n_towers = len(self.towers.positions)
        values = (self.run.max_stages + 1) * (n_towers + 6)
        if values > MAX_TRAJECTORY_VALUES:
            limit = MAX_TRAJECTORY_VALUES // (n_towers + 6) - 1
            raise _FieldError(
                "run.max_stages",
                f"at most {limit} with {n_towers} towers (the trajectory keeps "
                f"(max_stages + 1) x (n_towers + 6) <= {MAX_TRAJECTORY_VALUES:.0e} numbers), "
                f"got {self.run.max_stages}",
            )
        return self

    def to_dict(self) -> dict[str, Any]:
        """The scenario as loaded, defaults filled in (the ``scenario`` of run.json).

        Plain lists and dicts (JSON and TOML), not the scenario's tuples.
        """
        return self.dump(mode="json")

    def dump(self, mode: str = "python") -> dict[str, Any]:
        """``model_dump`` with each part's own fields put back in their sections."""
        data = self.model_dump(mode=mode)
        for name in ("receiver", "producer"):
            data[name].update(getattr(self, name).options)
        return data

    def _not_applying(self) -> list[tuple[str, str, str]]:
        """``(section, field, why)`` of every field the chosen parts do not use (from the
        registry's declarations, :meth:`_PartSection.not_applying`)."""
        return [
            (name, key, why)
            for name in ("receiver", "producer")
            for key, why in getattr(self, name).not_applying()
        ]

    def receiver_law_section(self) -> Any:
        """The section the receiver's law is built from: ``[receiver] law``, ``exponent`` and
        ``reference_distance`` where given, each defaulting to the world's."""
        rx = self.receiver
        update = {
            key: getattr(rx, key)
            for key in ("law", "exponent", "reference_distance")
            if getattr(rx, key) is not None
        }
        return self.world.model_copy(update=update) if update else self.world

    def receiver_noise(self) -> dict[str, Any] | None:
        """The receiver's model of the noise: ``[receiver] noise``, default the world's."""
        return self.world.noise if self.receiver.noise is None else self.receiver.noise

    def ignored_fields(self) -> tuple[str, ...]:
        """Dotted paths of the fields that were given but do not apply to the chosen models.

        E.g. ``("producer.horizon",)`` for an LQR producer given a horizon. A field counts as
        given when the input had it (a dictionary from :meth:`to_dict` has every field).
        """
        out = []
        for section, key, _ in self._not_applying():
            part = getattr(self, section)
            given = key in part.options or (
                key in part.model_fields_set and getattr(part, key, None) is not None
            )
            if given:
                out.append(f"{section}.{key}")
        return tuple(out)

    def applied_dict(self) -> dict[str, Any]:
        """:meth:`to_dict` without the fields that do not apply to the chosen models.

        Leaves out every field of :meth:`ignored_fields` and the defaults of the same fields
        (an LQR producer's ``horizon`` and ``solver``, the simple receiver's ``disturbance``),
        so a report shows only settings that applied.
        """
        data = self.to_dict()
        for section, key, _ in self._not_applying():
            data[section].pop(key, None)
        for key in ("law", "exponent", "reference_distance", "noise"):
            if getattr(self.receiver, key) is None:  # the default: the receiver models the world's
                data["receiver"].pop(key, None)
        for key in ("exponent", "reference_distance"):
            if getattr(self.world, key) is None:  # not log-distance, or its default
                data["world"].pop(key, None)
        for key in ("reference", "limits", "observation"):  # not given: the paper's producer
            if getattr(self.producer, key) is None:
                data["producer"].pop(key, None)
        return data

    def with_changes(
        self, changes: dict[str, Any], *, file: str | None = None, warn: bool = True
    ) -> Scenario:
        """This scenario with some fields replaced (dotted paths), validated like a file.

        ``scenario.with_changes({"producer.solver": "daqp"}, file="x.toml (--solver)")``.
        Warns (when ``warn``) only about changed fields that do not apply: the others were
        warned about when this scenario was loaded.

        Raises
        ------
        ScenarioError
            A path that is not ``section.field``, or an invalid new value.
        """
        data = self.to_dict()
        for path, value in changes.items():
            section, _, key = path.partition(".")
            part = _SECTIONS.get(section)
            own = _own_field_names(section)
            if not section or part is None or (key not in part.model_fields and key not in own):
                raise ScenarioError(_dotted(path.split(".")), "not a field of a scenario", file)
            data[section][key] = value
        scenario = scenario_from_dict(data, file=file, warn=False)
        if warn:
            for warning in scenario.field_warnings(file):
                if warning.path in changes:
                    warnings.warn(warning, stacklevel=2)
        return scenario

    def field_warnings(self, file: str | None = None) -> tuple[ScenarioWarning, ...]:
        """One :class:`~illusion.errors.ScenarioWarning` per field of :meth:`ignored_fields`."""
        why = {f"{sec}.{key}": text for sec, key, text in self._not_applying()}
        return tuple(ScenarioWarning(path, why[path], file) for path in self.ignored_fields())


_SECTIONS: dict[str, type[BaseModel]] = {
    "": Scenario,
    "towers": Towers,
    "receiver": ReceiverSection,
    "producer": ProducerSection,
    "run": RunSection,
    "world": WorldSection,
}


def _own_field_names(section: str) -> set[str]:
    """The registered parts' own fields of a section (``[receiver]``'s toy ``radius``)."""
    kind = {"receiver": "receiver", "producer": "producer"}.get(section)
    if kind is None:
        return set()
    return {f for part in registry.components(kind) for f in part.own_fields}


# A part's own field may not take the name of a shared field of its section (it would shadow
# what the user wrote there).
registry.reserve("receiver", tuple(ReceiverSection.model_fields))
registry.reserve("producer", tuple(ProducerSection.model_fields))
registry.reserve("detector", tuple(DetectorSection.model_fields))


#: Top-level keys of a sweep file (see :mod:`illusion.sweeps.spec`).
_SWEEP_KEYS = ("scenario", "grid", "random")

_EXPECTED = {
    "float_type": "a number",
    "int_type": "an integer",
    "string_type": "a string",
    "tuple_type": "an array",
    "list_type": "an array",
    "model_type": "a table",
    "model_attributes_type": "a table",
    "dict_type": "a table",
    "bool_type": "a boolean",
}


def _unknown_key_message(loc: tuple[Any, ...]) -> str:
    parent = ".".join(str(p) for p in loc[:-1])
    model = _SECTIONS.get(parent)
    key = str(loc[-1])
    shown = repr(key) if len(key) <= 60 and key.isprintable() else quote(key)
    if model is None:
        return f"unknown key {shown}"
    valid = [f for f in model.model_fields if f != "options"]
    valid += sorted(_own_field_names(parent))
    near = difflib.get_close_matches(key[:100], valid, n=1, cutoff=0.0)
    hint = f"; did you mean {near[0]!r}?" if near else ""
    return f"unknown key {shown}{hint}"


def _message(err: dict[str, Any]) -> str:
    kind = err["type"]
    if kind == "extra_forbidden":
        return _unknown_key_message(err["loc"])
    if kind == "missing":
        return "missing required key"
    value = err.get("input")
    if kind == "finite_number" or (kind == "float_type" and _is_nan(value)):
        return "must be a finite number (not NaN or infinite)"
    if kind == "float_type" and isinstance(value, int) and not isinstance(value, bool):
        return f"must be a finite number, not {describe(value)} (beyond float64)"
    if kind in _EXPECTED:
        return f"must be {_EXPECTED[kind]}, not {describe(err.get('input'))}"
    ctx = err.get("ctx") or {}
    if kind == "value_error" and "error" in ctx:
        return str(ctx["error"])
    if kind in ("too_short", "too_long") and "field_type" in ctx:
        n = ctx.get("min_length") if kind == "too_short" else ctx.get("max_length")
        return f"expected {n} items, got {ctx.get('actual_length')}"
    return err["msg"][0].lower() + err["msg"][1:]


def _loc(err: dict[str, Any]) -> list[Any]:
    # pydantic adds the union member or validator name to loc ('tuple[float, ...]',
    # 'function-after[...]'); an unknown key (the last part of extra_forbidden) is the user's.
    loc = list(err["loc"])
    keep_last = err["type"] == "extra_forbidden"
    body = loc[:-1] if keep_last else loc
    body = [p for p in body if not (isinstance(p, str) and "[" in p)]
    return [*body, loc[-1]] if keep_last and loc else body


def _first_error(exc: ValidationError) -> ScenarioError:
    errors = exc.errors(include_url=False)
    # A misspelt key shows up twice, as unknown and as missing: name the misspelling first,
    # with its nearest valid key, which tells the user what to fix.
    extra = [e for e in errors if e["type"] == "extra_forbidden"]
    if extra:
        err = extra[0]
    else:
        # Of the errors of one field (the members of a union like Q's), the deepest is the
        # most precise: Q = [[1, "a"], ...] is about Q.0.1, not "Q.0 must be a number".
        field = _loc(errors[0])[:2]
        err = max((e for e in errors if _loc(e)[:2] == field), key=lambda e: len(_loc(e)))
    ctx = err.get("ctx") or {}
    parts = _loc(err)
    if err["type"] == "value_error" and isinstance(ctx.get("error"), _FieldError):
        parts = [*parts, *ctx["error"].field.split(".")]
    return ScenarioError(_dotted(parts), _message(err))


def _is_nan(value: Any) -> bool:
    return isinstance(value, float) and not math.isfinite(value)


def _check_nesting(data: dict[str, Any]) -> None:
    """Refuse arrays or tables nested deeper than :data:`MAX_NESTING` (without recursion)."""
    stack: list[tuple[Any, tuple[Any, ...]]] = [(data, ())]
    while stack:
        value, parts = stack.pop()
        if len(parts) > MAX_NESTING:
            field = []
            for p in parts:
                if not isinstance(p, str) or len(field) == 2:
                    break
                field.append(p)
            raise ScenarioError(
                _dotted(field), f"arrays or tables nested more than {MAX_NESTING} levels deep"
            )
        if isinstance(value, dict):
            stack.extend((v, (*parts, k)) for k, v in value.items())
        elif isinstance(value, (list, tuple)):
            stack.extend((v, (*parts, i)) for i, v in enumerate(value))


def _check_kind(data: dict[str, Any]) -> None:
    """A sweep file is not a scenario: say so, not "unknown key 'grid'"."""
    keys = set(data)
    if "scenario" in keys or (keys & {"grid", "random"} and not keys & {"towers", "receiver"}):
        raise ScenarioError("", "this is a sweep file (use `illusion sweep`)")


def scenario_from_dict(
    data: dict[str, Any],
    *,
    file: str | None = None,
    name: str | None = None,
    warn: bool = True,
) -> Scenario:
    """Validate a scenario given as a dictionary (as parsed from TOML).

    Parameters
    ----------
    data : dict
        The scenario's tables, as parsed from TOML (or :meth:`Scenario.to_dict`).
    file : str, optional
        The file it came from, named in errors and warnings.
    name : str, optional
        The scenario's ``name`` when ``data`` has none (e.g. the file's stem).
    warn : bool
        Emit one :class:`~illusion.errors.ScenarioWarning` (``warnings.warn``) per field of
        :meth:`Scenario.ignored_fields`. Pass ``False`` where many scenarios are built from one
        base (a sweep's cases) or a scenario is re-validated.

    Raises
    ------
    ScenarioError
        The first problem found, with its field path (and ``file`` when given).
    """
    try:
        if not isinstance(data, dict):
            raise ScenarioError("", f"a scenario must be a table, not {describe(data)}")
        _check_nesting(data)
        data = _plain(data)
        _check_nesting(data)  # a numpy array's dimensions nest too
        _check_kind(data)
        if name is not None and "name" not in data:
            data["name"] = name
        try:
            scenario = Scenario.model_validate(data)
        except ValidationError as exc:
            raise _first_error(exc) from None
    except ScenarioError as err:
        raise err.with_file(file) if file else err from None
    if warn:
        for warning in scenario.field_warnings(file):
            warnings.warn(warning, stacklevel=2)
    return scenario


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; a missing, unreadable or invalid file is a
    :class:`~illusion.errors.ScenarioError`."""
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError("", "no such file", file) from None
    except IsADirectoryError:
        raise ScenarioError("", "is a directory, not a file", file) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError("", f"cannot read the file ({exc.__class__.__name__})", file) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("", f"invalid TOML: {exc}", file) from None
    except RecursionError:
        line, key = _deepest(text)
        raise ScenarioError(
            key,
            f"invalid TOML: arrays or tables nested too deeply (line {line}; a scenario needs "
            f"at most {MAX_NESTING} levels)",
            file,
        ) from None


def _deepest(text: str) -> tuple[int, str]:
    """Line and key (``section.key``) where brackets nest deepest, for the message only.

    A light scan: strings and comments are skipped, ``[`` and ``{`` counted.
    """
    depth = best = 0
    line = best_line = 1
    section, key, best_key = "", "", ""
    i, n = 0, len(text)
    while i < n:
        ch = text[i]
        if ch == "\n":
            line += 1
        elif ch == "#":
            while i < n and text[i] != "\n":
                i += 1
            continue
        elif ch in "\"'":
            triple = text.startswith(ch * 3, i)
            end = text.find(ch * 3 if triple else ch, i + (3 if triple else 1))
            while ch == '"' and end > 0 and text[end - 1] == "\\":
                end = text.find(ch * 3 if triple else ch, end + 1)
            stop = n if end < 0 else end + (3 if triple else 1)
            line += text.count("\n", i, stop)
            i = stop
            continue
        elif ch in "[{":
            if depth == 0 and ch == "[" and not _line_before(text, i).strip():
                m = re.match(r"\[\[?\s*([A-Za-z0-9_.\- ]+?)\s*\]", text[i:])
                section = m.group(1).replace(" ", "") if m else ""
            depth += 1
            if depth > best:
                best, best_line, best_key = depth, line, ".".join(p for p in (section, key) if p)
        elif ch in "]}":
            depth = max(depth - 1, 0)
        elif depth == 0 and ch == "=":
            key = _line_before(text, i).strip().strip("\"'")
        i += 1
    return best_line, best_key if re.fullmatch(r"[A-Za-z0-9_.\-]*", best_key) else ""


def _line_before(text: str, i: int) -> str:
    return text[text.rfind("\n", 0, i) + 1 : i]


def shipped_scenarios() -> tuple[str, ...]:
    """Names of the scenarios shipped with the package (``load_scenario(name)`` loads one)."""
    folder = resources.files("illusion") / "scenarios"
    return tuple(
        sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))
    )


def shipped_name(name: str | Path) -> str | None:
    """The shipped scenario ``name`` names (``paper-mpc`` or ``paper-mpc.toml``, no folder),
    or ``None``."""
    path = Path(name)
    if len(path.parts) != 1:
        return None
    stem = path.name[: -len(".toml")] if path.name.endswith(".toml") else path.name
    return stem if stem in shipped_scenarios() else None


def load_scenario(path: str | Path | Mapping[str, Any], *, warn: bool = True) -> Scenario:
    """Read and validate a scenario: a TOML file, the name of a shipped scenario, or its tables.

    ``load_scenario("scenarios/paper-mpc.toml")`` reads that file; ``load_scenario("paper-mpc")``
    (when no such file exists) loads the scenario shipped with the package, from anywhere.
    ``name`` defaults to the file's stem. A mapping (the tables as parsed from TOML) is
    validated as by :func:`scenario_from_dict`. ``warn`` as in :func:`scenario_from_dict`.

    Raises
    ------
    InputError
        At ``path``: neither a path (``str``, ``os.PathLike``) nor a mapping, or a path that
        no file system can hold (a NUL character).
    ScenarioError
        The file is missing (and no shipped scenario has that name: the message lists them),
        unreadable, invalid TOML, a sweep file, or an invalid scenario.
    """
    if isinstance(path, Mapping):
        return scenario_from_dict(dict(path), warn=warn)
    if isinstance(path, bool) or not isinstance(path, (str, os.PathLike)):
        raise InputError(
            "path",
            f"expected a scenario file (str or os.PathLike), a shipped scenario's name or a "
            f"mapping of its tables, not {describe(path)}",
        )
    try:
        path = Path(path)
        exists = path.exists()
    except (TypeError, ValueError) as exc:  # bytes from os.PathLike, an embedded NUL
        raise InputError("path", f"not a usable file name ({exc})") from None
    if not exists and len(path.parts) == 1:
        # A bare name (no folder): a shipped scenario, if there is one.
        stem = shipped_name(path)
        if stem is None:
            raise ScenarioError(
                "",
                f"no such file, nor a shipped scenario (shipped: {', '.join(shipped_scenarios())})",
                str(path),
            )
        resource = resources.files("illusion") / "scenarios" / f"{stem}.toml"
        with resources.as_file(resource) as real:
            return scenario_from_dict(read_toml(real), file=str(real), name=stem, warn=warn)
    return scenario_from_dict(read_toml(path), file=str(path), name=path.stem, warn=warn)
