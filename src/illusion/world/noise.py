"""Measurement noise of the received intensities: the world's truth and each agent's model.

The paper's world is noise-free. Beyond it, what a receiver measures is the intensity of the
world's law (eq. extr_sensor_map) perturbed by one of:

* :class:`LogNormal` shadowing, ``r~ = r 10^(X / 10)``, ``X ~ N(0, sigma_db^2)``: the standard
  RSS model, Gaussian in dB;
* :class:`AdditiveGaussian`, ``r~ = r + sigma X``, ``X ~ N(0, 1)``, on the linear intensity;
* :class:`BoundedRelative`, ``r~ = r (1 + b U)``, ``U ~ U(-1, 1)``: every reading within a
  known relative bound (the set-valued receiver's model);
* :data:`NO_NOISE`: the paper.

Each model names the space its estimators work in (:meth:`NoiseModel.to_measurement`: dB for
log-normal noise, where it is additive and Gaussian; the linear intensity otherwise) and the
standard deviation of a reading there (:meth:`NoiseModel.std`), which the estimators weigh
residuals by and the Fisher information is built from. Draws come from the generator passed
in (the world's ``world`` stream, :func:`illusion.config.build.seed_streams`); the noise-free
model draws nothing, so turning noise on or off changes no other stream.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from illusion.errors import InputError

__all__ = [
    "NO_NOISE",
    "AdditiveGaussian",
    "BoundedRelative",
    "LogNormal",
    "NoNoise",
    "NoiseModel",
    "noise_model",
]

#: Log-normal shadowing's ``sigma_db`` range: below 1e-6 dB its weights ``sigma^-2`` leave
#: the range where a fix's information matrix is resolved; 100 dB is beyond any channel.
SIGMA_DB_RANGE = (1e-6, 100.0)

#: Additive Gaussian noise's ``sigma`` range (intensities are within ``1e-100 .. 1e100``
#: of their calibration, :data:`illusion.config.scenario.CALIBRATION_RANGE`): ``sigma^-2``
#: stays finite in float64.
SIGMA_RANGE = (1e-100, 1e100)

BOUNDS_WHY = "the estimators' weights 1 / sigma^2 must stay finite and resolvable in float64"

#: ``10 / ln 10``: ``d(10 log10 r) / dr = DB_PER_NEPER / r``.
DB_PER_NEPER = 10.0 / math.log(10.0)


class NoiseModel:
    """A model of the noise on each measured intensity, independent across towers and stages.

    Subclasses are frozen dataclasses.
    """

    kind: str = ""

    @property
    def is_none(self) -> bool:
        """Whether readings are exact (nothing is drawn)."""
        return False

    def sample(self, r: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A noisy reading of the exact intensities ``r``, ``(n_towers,) array``."""
        raise NotImplementedError

    def to_measurement(self, r: np.ndarray) -> np.ndarray:
        """``z = g(r)``: the reading in the space where the noise is (about) additive."""
        return np.asarray(r, dtype=float)

    def from_measurement(self, z: np.ndarray) -> np.ndarray:
        """``g^-1(z)``: the intensity of a reading given in the measurement space."""
        return np.asarray(z, dtype=float)

    def derivative(self, r: np.ndarray) -> np.ndarray:
        """``g'(r)``, ``(n_towers,) array`` (the chain rule of the estimators' Jacobians)."""
        return np.ones_like(np.asarray(r, dtype=float))

    def std(self, r: np.ndarray) -> np.ndarray:
        """Standard deviation of ``z = g(r~)`` around ``g(r)`` given the exact ``r``."""
        raise NotImplementedError

    def std_derivative(self, r: np.ndarray) -> np.ndarray:
        """``d std / dr``, ``(n_towers,) array``: 0 where the noise does not depend on the
        intensity (log-normal in dB, additive Gaussian); the weighted least-squares fix's
        Jacobian needs it where it does (bounded relative noise)."""
        return np.zeros_like(np.asarray(r, dtype=float))

    def describe(self) -> dict[str, float | str]:
        """The model as its scenario table (``{"kind": ..., ...}``)."""
        raise NotImplementedError


@dataclass(frozen=True)
class NoNoise(NoiseModel):
    """Exact readings (the paper)."""

    kind: str = "none"

    @property
    def is_none(self) -> bool:
        return True

    def sample(self, r, rng):
        return r

    def std(self, r):
        return np.zeros_like(np.asarray(r, dtype=float))

    def describe(self):
        return {"kind": self.kind}


@dataclass(frozen=True)
class LogNormal(NoiseModel):
    """Log-normal shadowing: ``10 log10 r~ = 10 log10 r + X``, ``X ~ N(0, sigma_db^2)``.

    Parameters
    ----------
    sigma_db : float
        ``> 0``, in dB (4 to 12 dB outdoors; 1 dB is a quiet room).
    """

    sigma_db: float = 1.0
    kind: str = "log-normal"

    def __post_init__(self) -> None:
        _positive("sigma_db", self.sigma_db, SIGMA_DB_RANGE)

    def sample(self, r, rng):
        x = rng.standard_normal(np.shape(r))
        return r * 10.0 ** (0.1 * self.sigma_db * x)

    def to_measurement(self, r):
        return 10.0 * np.log10(r)

    def from_measurement(self, z):
        return 10.0 ** (0.1 * np.asarray(z, dtype=float))

    def derivative(self, r):
        return DB_PER_NEPER / np.asarray(r, dtype=float)

    def std(self, r):
        return np.full(np.shape(r), float(self.sigma_db))

    def describe(self):
        return {"kind": self.kind, "sigma_db": float(self.sigma_db)}


@dataclass(frozen=True)
class AdditiveGaussian(NoiseModel):
    """Additive Gaussian noise on the linear intensity: ``r~ = r + sigma X``.

    A reading can come out non-positive (no distance gives it); the paper's receivers then say
    their I-state is empty.

    Parameters
    ----------
    sigma : float
        ``> 0``, in the intensity's unit.
    """

    sigma: float = 1e-4
    kind: str = "gaussian"

    def __post_init__(self) -> None:
        _positive("sigma", self.sigma, SIGMA_RANGE)

    def sample(self, r, rng):
        return r + self.sigma * rng.standard_normal(np.shape(r))

    def std(self, r):
        return np.full(np.shape(r), float(self.sigma))

    def describe(self):
        return {"kind": self.kind, "sigma": float(self.sigma)}


@dataclass(frozen=True)
class BoundedRelative(NoiseModel):
    """Bounded relative noise: ``r~ = r (1 + b U)``, ``U ~ U(-1, 1)``, so
    ``r~ / (1 + b) <= r <= r~ / (1 - b)`` always.

    Its standard deviation ``b r / sqrt(3)`` is what the least-squares and Kalman receivers
    weigh by (a second-moment model; the set-valued receiver uses the bound itself).

    Parameters
    ----------
    bound : float
        ``b``, ``0 < b < 1``.
    """

    bound: float = 0.01
    kind: str = "bounded"

    def __post_init__(self) -> None:
        _positive("bound", self.bound)
        if self.bound >= 1:
            raise InputError("bound", f"must be below 1 (a relative bound), got {self.bound!r}")

    def sample(self, r, rng):
        return r * (1.0 + self.bound * rng.uniform(-1.0, 1.0, np.shape(r)))

    def std(self, r):
        return self.bound * np.abs(np.asarray(r, dtype=float)) / math.sqrt(3.0)

    def std_derivative(self, r):
        return self.bound * np.sign(np.asarray(r, dtype=float)) / math.sqrt(3.0)

    def describe(self):
        return {"kind": self.kind, "bound": float(self.bound)}


#: Exact readings (the paper's world).
NO_NOISE = NoNoise()

_KINDS = {
    "none": (NoNoise, ()),
    "log-normal": (LogNormal, ("sigma_db",)),
    "gaussian": (AdditiveGaussian, ("sigma",)),
    "bounded": (BoundedRelative, ("bound",)),
}


def noise_model(spec: dict | NoiseModel | None) -> NoiseModel:
    """The model a scenario's ``noise`` table describes (``{"kind": "log-normal", ...}``).

    Raises
    ------
    InputError
        At ``kind`` or the model's own field.
    """
    if spec is None:
        return NO_NOISE
    if isinstance(spec, NoiseModel):
        return spec
    if not isinstance(spec, dict):
        raise InputError("", f"expected a table {{kind = ...}}, got {spec!r}")
    kind = spec.get("kind", "none")
    if kind not in _KINDS:
        raise InputError(
            "kind", f"unknown noise kind {kind!r}, expected one of {', '.join(_KINDS)}"
        )
    cls, fields = _KINDS[kind]
    unknown = [k for k in spec if k != "kind" and k not in fields]
    if unknown:
        raise InputError(unknown[0], f"unknown key {unknown[0]!r} for {kind!r} noise")
    missing = [k for k in fields if k not in spec]
    if missing:  # a noise level is a modelling choice: never a silent default
        raise InputError(missing[0], f"{kind!r} noise needs {missing[0]!r}")
    return cls(**{k: spec[k] for k in fields if k in spec})


def _positive(name: str, value: float, bounds: tuple[float, float] | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(name, f"must be a number, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise InputError(name, f"must be a finite number > 0, got {value!r}")
    if bounds is not None and not bounds[0] <= value <= bounds[1]:
        raise InputError(
            name, f"must be within [{bounds[0]:g}, {bounds[1]:g}] ({BOUNDS_WHY}), got {value!r}"
        )
