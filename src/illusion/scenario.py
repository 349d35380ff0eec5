"""Scenario files (TOML): the schema, validation and loading.

The schema is ``../shared/spec/INTERFACE.md``'s. Validation is pydantic's, with the checks
the mathematics needs on top (towers in general position, ``K_r != 0``, symmetric positive
definite ``Q`` and ``R``, ``Theta`` with ``min <= max``). Every failure becomes one
:class:`~illusion.errors.ScenarioError` naming the file and the dotted field path.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from illusion.errors import ScenarioError
from illusion.producers.model import check_controllable, weight_matrix
from illusion.sensing import check_general_position

Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]
Interval = Annotated[list[float], Field(min_length=2, max_length=2)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=False)


class Towers(_Section):
    """``[towers]``: positions ``t^(i)`` and calibration intensities ``s_c^(i)``."""

    positions: list[Vec2] = Field(description="t^(i), 3 or more, in general position")
    calibration: list[Annotated[float, Field(gt=0)]] | None = Field(
        default=None, description="s_c^(i) > 0, one per tower; 1.0 each by default"
    )

    @field_validator("positions")
    @classmethod
    def _general_position(cls, positions: list[list[float]]) -> list[list[float]]:
        try:
            check_general_position(np.array(positions, dtype=float), path="")
        except ScenarioError as exc:
            raise ValueError(exc.message) from None
        return positions

    @model_validator(mode="after")
    def _calibration(self) -> Towers:
        if self.calibration is None:
            object.__setattr__(self, "calibration", [1.0] * len(self.positions))
        elif len(self.calibration) != len(self.positions):
            raise _FieldError(
                "calibration",
                f"expected {len(self.positions)} numbers (one per tower), "
                f"got {len(self.calibration)}",
            )
        return self


class ReceiverSection(_Section):
    """``[receiver]``: the receiver model, ``K_r``, ``x_G^r``, ``omega^r_1`` and ``Theta``."""

    model: Literal["simple", "advanced", "motion-aware"] = "simple"
    gain: float = Field(description="K_r, scalar, non-zero")
    goal: Vec2 = Field(description="x_G^r")
    start: Vec2 = Field(description="omega^r_1 = iota^r_1")
    disturbance: Annotated[list[Interval], Field(min_length=2, max_length=2)] | None = Field(
        default=None, description="Theta, [min, max] per axis; advanced and motion-aware only"
    )

    @field_validator("gain")
    @classmethod
    def _gain(cls, gain: float) -> float:
        try:
            check_controllable(gain)
        except ScenarioError as exc:
            raise ValueError(exc.message) from None
        return gain

    @field_validator("disturbance")
    @classmethod
    def _theta(cls, theta: list[list[float]] | None) -> list[list[float]] | None:
        if theta is not None:
            for axis, (lo, hi) in enumerate(theta):
                if lo > hi:
                    raise ValueError(f"axis {axis}: min {lo:g} > max {hi:g}")
        return theta

    @model_validator(mode="after")
    def _needs_theta(self) -> ReceiverSection:
        if self.model != "simple" and self.disturbance is None:
            raise _FieldError(
                "disturbance",
                f"the {self.model!r} receiver model needs Theta, [[min, max], [min, max]]",
            )
        return self


Weight = list[float] | list[list[float]]


class ProducerSection(_Section):
    """``[producer]``: the policy, ``x_G^p``, the weights ``Q, R`` and the MPC settings."""

    policy: Literal["lqr", "mpc"] = "lqr"
    goal: Vec2 = Field(default=[0.0, 0.0], description="x_G^p, any point")
    Q: Weight = Field(default=[1.0, 1.0, 1.0, 1.0], description="4 diagonal numbers or 4x4, SPD")
    R: Weight = Field(default=[1.0, 1.0], description="2 diagonal numbers or 2x2, SPD")
    horizon: int = Field(default=10, ge=0, description="mpc: N of C-OPT(k, N)")
    solver: str = Field(default="auto", description="mpc: the QP back-end")

    @field_validator("solver")
    @classmethod
    def _solver(cls, solver: str) -> str:
        from illusion.producers.mpc import MPC_SOLVERS

        if solver not in MPC_SOLVERS:
            near = difflib.get_close_matches(solver, MPC_SOLVERS, n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise ValueError(
                f"unknown solver {solver!r}, expected one of {', '.join(MPC_SOLVERS)}{hint}"
            )
        return solver

    @field_validator("Q")
    @classmethod
    def _q(cls, Q: Weight) -> Weight:
        return _spd(Q, 4)

    @field_validator("R")
    @classmethod
    def _r(cls, R: Weight) -> Weight:
        return _spd(R, 2)


def _spd(value: Weight, n: int) -> Weight:
    try:
        weight_matrix(value, n, "")
    except ScenarioError as exc:
        raise ValueError(exc.message) from None
    return value


class RunSection(_Section):
    """``[run]``: termination ``||e_k|| < tolerance``, a stage budget and the goal radius.

    ``goal_radius`` decides ``producer_goal_reached``: ``||omega^r - x_G^p|| < goal_radius``.
    """

    tolerance: float = Field(default=0.005, gt=0)
    max_stages: int = Field(default=1000, ge=1)
    goal_radius: float = Field(
        default=0.01, gt=0, description="producer_goal_reached: ||omega^r - x_G^p|| < goal_radius"
    )


class Scenario(_Section):
    """A whole scenario file. Build one with :func:`load_scenario` or :func:`scenario_from_dict`."""

    name: str = "scenario"
    towers: Towers
    receiver: ReceiverSection
    producer: ProducerSection = ProducerSection()
    run: RunSection = RunSection()

    def to_dict(self) -> dict[str, Any]:
        """The scenario as loaded, defaults filled in (the ``scenario`` of run.json)."""
        return self.model_dump(mode="json")


class _FieldError(ValueError):
    """A model-level check that belongs to one field (so the path names it)."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(message)


_SECTIONS: dict[str, type[BaseModel]] = {
    "": Scenario,
    "towers": Towers,
    "receiver": ReceiverSection,
    "producer": ProducerSection,
    "run": RunSection,
}


def _unknown_key_message(loc: tuple[Any, ...]) -> str:
    parent = ".".join(str(p) for p in loc[:-1])
    model = _SECTIONS.get(parent)
    key = str(loc[-1])
    if model is None:
        return f"unknown key {key!r}"
    valid = list(model.model_fields)
    near = difflib.get_close_matches(key, valid, n=1, cutoff=0.0)
    hint = f"; did you mean {near[0]!r}?" if near else ""
    return f"unknown key {key!r}{hint}"


def _message(err: dict[str, Any]) -> str:
    kind = err["type"]
    if kind == "extra_forbidden":
        return _unknown_key_message(err["loc"])
    if kind == "missing":
        return "missing required key"
    if kind == "finite_number":
        return "must be a finite number (not NaN or infinite)"
    ctx = err.get("ctx") or {}
    if kind == "value_error" and "error" in ctx:
        exc = ctx["error"]
        return str(exc)
    if kind in ("too_short", "too_long") and "field_type" in ctx:
        n = ctx.get("min_length") if kind == "too_short" else ctx.get("max_length")
        return f"expected {n} items, got {ctx.get('actual_length')}"
    return err["msg"][0].lower() + err["msg"][1:]


def _path(loc: tuple[Any, ...]) -> str:
    # pydantic adds the union member or validator name to loc ('list[float]', 'function-after').
    return ".".join(str(p) for p in loc if not (isinstance(p, str) and "[" in p))


def _first_error(exc: ValidationError) -> ScenarioError:
    errors = exc.errors(include_url=False)
    # A misspelt key shows up twice, as unknown and as missing: name the misspelling first,
    # with its nearest valid key, which tells the user what to fix.
    extra = [e for e in errors if e["type"] == "extra_forbidden"]
    err = extra[0] if extra else errors[0]
    ctx = err.get("ctx") or {}
    path = _path(err["loc"])
    if err["type"] == "value_error" and isinstance(ctx.get("error"), _FieldError):
        path = ".".join([p for p in (path, ctx["error"].field) if p])
    if err["type"] == "nan" or (
        err["type"] in ("float_parsing", "float_type") and _is_nan(err.get("input"))
    ):
        return ScenarioError(path, "must be a finite number (not NaN or infinite)")
    return ScenarioError(path, _message(err))


def _is_nan(value: Any) -> bool:
    return isinstance(value, float) and not math.isfinite(value)


def scenario_from_dict(
    data: dict[str, Any], *, file: str | None = None, name: str | None = None
) -> Scenario:
    """Validate a scenario given as a dictionary (as parsed from TOML).

    Raises
    ------
    ScenarioError
        The first problem found, with its field path (and ``file`` when given).
    """
    data = dict(data)
    if name is not None and "name" not in data:
        data["name"] = name
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        err = _first_error(exc)
        raise err.with_file(file) if file else err from None


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; a missing, unreadable or invalid file is a :class:`ScenarioError`."""
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError("", "no such file", file) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError("", f"cannot read the file ({exc.__class__.__name__})", file) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("", f"invalid TOML: {exc}", file) from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file; ``name`` defaults to the file's stem."""
    path = Path(path)
    return scenario_from_dict(read_toml(path), file=str(path), name=path.stem)
