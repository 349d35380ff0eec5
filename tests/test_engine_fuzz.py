"""Fuzz: the compiled engines against the reference loop (the specification), at the edges.

Random scenes of each compiled family (``illusion.fastloop``: the paper's receivers under
each law, LQR and riccati MPC; ``illusion.fastnoise``: a Kalman receiver under log-normal or
Gaussian noise, honest or attacked by LQR or riccati MPC, with innovation detectors), with
robots starting on a tower, next to one (1e-12..1e-3 away) or anywhere, law parameters from
their ends (exponents 7.2e-12..10 and reference distances 1.5e-154..1e3, the smallest
float64 keeps a digit with, and now and then one the scenario refuses) and calibrations at
the ends of their range (1e-100, 1e100). Either both engines raise the same error, or both make
a run with the same stages, outcome and reason and the same numbers to 1e-9 of their size
(``tests/test_fastloop.py``'s tolerance); the compiled run says whether the kernel made it
or handed it back (``Run.engine``). Never a different error, never a crash.
"""

from __future__ import annotations

import warnings

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from illusion import ScenarioError, scenario_from_dict, simulate

TOWERS = [[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]]

#: The ends of the laws' parameters (the smallest accepted, ``config.scenario._law_parameter``:
#: an exponent of 7.1e-12 and a ``d0`` of 1.49e-154, and one below each, refused at load) and
#: of the calibration range, and values between.
EXPONENTS = [1e-300, 7.2e-12, 1e-11, 1e-9, 1e-3, 0.5, 2.0, 3.5, 10.0]
REFERENCE_DISTANCES = [1e-300, 1.5e-154, 1e-150, 1e-12, 1e-3, 1.0, 30.0, 1e3]
CALIBRATIONS = [1e-100, 1e-30, 1.0, 1e30, 1e100]


@st.composite
def _point_of(draw, scale: float, shift: np.ndarray) -> list[float]:
    """A start on a tower, next to one, or anywhere in the scene."""
    where = draw(st.sampled_from(["on", "next to", "anywhere"]))
    if where == "anywhere":
        u = np.array([draw(st.floats(-1, 1)), draw(st.floats(-1, 1))])
        return (shift + scale * (20.0 + 50.0 * u)).tolist()
    tower = shift + scale * np.array(TOWERS[draw(st.integers(0, 2))])
    if where == "on":
        return tower.tolist()
    angle = draw(st.floats(0, 2 * np.pi))
    away = 10.0 ** draw(st.floats(-12, -3))
    return (tower + away * np.array([np.cos(angle), np.sin(angle)])).tolist()


@st.composite
def _calibration(draw) -> list[float]:
    """The paper's calibration, or each tower's from the ends of the range and between."""
    if draw(st.booleans()):
        return [1.0, 1.0, 1.0]
    return [draw(st.sampled_from(CALIBRATIONS)) for _ in range(3)]


@st.composite
def _world(draw) -> dict:
    law = draw(st.sampled_from(["calibrated", "free-space", "log-distance"]))
    world: dict = {"law": law}
    if law == "log-distance":
        world["exponent"] = draw(
            st.one_of(st.sampled_from(EXPONENTS), st.floats(-11.1, 1).map(lambda e: 10.0**e))
        )
        world["reference_distance"] = draw(
            st.one_of(
                st.sampled_from(REFERENCE_DISTANCES), st.floats(-153.8, 3).map(lambda e: 10.0**e)
            )
        )
    return world


@st.composite
def _producer(draw, point, policies=("lqr", "mpc")) -> dict:
    policy = draw(st.sampled_from(policies))
    if policy == "none":
        return {"policy": "none"}
    weights = st.floats(-2, 1).map(lambda e: 10.0**e)
    producer = {
        "policy": policy,
        "goal": point,
        "Q": [draw(weights) for _ in range(4)],
        "R": [draw(weights) for _ in range(2)],
    }
    if policy == "mpc":
        producer.update(horizon=draw(st.integers(0, 10)), solver="riccati")
    return producer


@st.composite
def paper_scenes(draw) -> dict:
    """The paper's family: its three towers scaled and moved, each receiver and law."""
    scale = 10.0 ** draw(st.floats(-1, 3))
    shift = np.array([draw(st.floats(-1e3, 1e3)), draw(st.floats(-1e3, 1e3))])
    model = draw(st.sampled_from(["simple", "advanced", "motion-aware"]))
    gain = draw(st.sampled_from([0.3, 0.05, 1.0, 1.9, -0.2, 2.5]))
    anywhere = (shift + scale * np.array([20.0, 30.0])).tolist()
    receiver = {
        "model": model,
        "gain": gain,
        "goal": anywhere,
        "start": draw(_point_of(scale, shift)),
    }
    if model != "simple":
        a, b = (draw(st.floats(0.05, 1.0)) * scale for _ in range(2))
        receiver["disturbance"] = [[-a, b], [-b, a]]
    calibration = draw(_calibration())
    return {
        "name": "fuzz",
        "towers": {
            "positions": (shift + scale * np.array(TOWERS)).tolist(),
            "calibration": calibration,
        },
        "world": draw(_world()),
        "receiver": receiver,
        "producer": draw(_producer((shift + scale * np.array([0.0, 0.0])).tolist())),
        "run": {"tolerance": 0.005 * scale, "max_stages": draw(st.integers(1, 40))},
    }


@st.composite
def kalman_scenes(draw) -> dict:
    """The noisy family: a Kalman receiver, honest towers or an omniscient attack."""
    world = draw(_world())
    if draw(st.booleans()):
        world["noise"] = {"kind": "log-normal", "sigma_db": draw(st.sampled_from([1e-3, 0.5, 3.0]))}
    else:
        world["noise"] = {"kind": "gaussian", "sigma": draw(st.sampled_from([1e-9, 2e-5, 5e-3]))}
    world["motion_noise"] = draw(st.sampled_from([0.0, 0.05]))
    receiver = {
        "model": "kalman",
        "gain": draw(st.sampled_from([0.1, 0.3, 1.0])),
        "goal": [40.0, 40.0],
        "start": draw(_point_of(1.0, np.zeros(2))),
        "process_noise": draw(st.sampled_from([0.05, 0.2])),
    }
    detectors = draw(
        st.sampled_from(
            [
                [],
                [{"kind": "chi-square", "false_alarm": 0.01}],
                [
                    {"kind": "chi-square", "false_alarm": 0.01},
                    {"kind": "window", "window": 4, "false_alarm": 0.01},
                ],
            ]
        )
    )
    return {
        "name": "fuzz",
        "towers": {
            "positions": TOWERS,
            "calibration": draw(_calibration()),
        },
        "world": world,
        "receiver": receiver,
        "producer": draw(_producer([30.0, 25.0], ("none", "lqr", "mpc"))),
        "detectors": detectors,
        "run": {
            "tolerance": draw(st.sampled_from([1e-9, 0.3])),
            "max_stages": draw(st.integers(1, 25)),
            "seed": draw(st.integers(0, 3)),
        },
    }


def _outcome(scenario, engine: str):
    """The run, or the error it raised (its type and message)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numpy's overflow warnings of the extreme laws
        try:
            return simulate(scenario, engine=engine), None
        except Exception as exc:  # compared below: the same error from both, or a failure
            return None, (type(exc), str(exc))


def _close(a: np.ndarray, b: np.ndarray, what: str, rtol: float = 1e-9) -> None:
    """``a`` is ``b`` to ``rtol`` of ``b``'s size, with its non-finite entries in place."""
    assert a.shape == b.shape, what
    finite = np.isfinite(b)
    assert np.array_equal(np.isfinite(a), finite), what
    scale = float(np.max(np.abs(b[finite]))) if finite.any() else 1.0
    x, y = a[finite], b[finite]
    assert np.all((x == y) | (np.abs(x - y) <= rtol * scale)), what


def _cond(S: np.ndarray) -> float:
    """The 2-norm condition number of ``S``, ``inf`` when it has no finite one."""
    if not np.all(np.isfinite(S)):
        return float("inf")
    sv = np.linalg.svd(S, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")


def _agree(data: dict, note=event) -> None:
    try:
        scenario = scenario_from_dict(data, warn=False)
    except ScenarioError:
        note("refused at load")
        return
    ref, ref_error = _outcome(scenario, "reference")
    ours, our_error = _outcome(scenario, "compiled")
    assert our_error == ref_error  # the same error from both, or none from either
    if ref is None:
        note(f"both raise {ref_error[0].__name__}")
        return
    assert ref.engine == "reference"
    assert ours.engine in ("compiled", "handed-back")
    note(f"{ours.engine}: {ref.outcome.value}")
    assert (ours.stages, ours.outcome, ours.reason) == (ref.stages, ref.outcome, ref.reason)
    for name in ("positions", "istates", "actions", "intensities"):
        _close(getattr(ours, name), getattr(ref, name), name)
    assert ours.detectors == ref.detectors
    # A statistic nu' S^-1 nu carries the round-off of S amplified by its condition number
    # (readings of 1e-3 dB against a metre of prior: 1e6): 1e-9 of the statistics' size, or
    # 1e3 eps per unit of that condition number.
    covs = [getattr(v, "innovation_cov", None) for v in ref.istate_values]
    cond = max((_cond(np.asarray(S)) for S in covs if S is not None), default=1.0)
    for name, s in ref.statistics.items():
        _close(ours.statistics[name], s, name, max(1e-9, 1e3 * np.finfo(float).eps * cond))


@settings(
    max_examples=100,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(paper_scenes())
def test_the_papers_family_is_the_reference_or_handed_back(data):
    _agree(data)


@settings(
    max_examples=50,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(kalman_scenes())
def test_the_kalman_family_is_the_reference_or_handed_back(data):
    _agree(data)


def test_a_kalman_run_whose_innovations_are_rounding_is_numerical_in_both_engines():
    """Found by this fuzz: readings of 1e30 under Gaussian noise of 1e-9 are innovations of
    one unit in the last place (1.4e14), which numpy's and numba's powers round apart; the
    filter then moved by centimetres between the engines, and the reference reported the
    run as fine. Readings whose rounding exceeds 1e-3 of their noise now end the run
    ``numerical`` at the fix (``estimation.unresolved_reading``), in both engines alike."""
    data = {
        "name": "fuzz",
        "towers": {"positions": TOWERS, "calibration": [1e30, 1e30, 1e-100]},
        "world": {
            "law": "log-distance",
            "exponent": 1e-11,
            "reference_distance": 1e-150,
            "noise": {"kind": "gaussian", "sigma": 1e-9},
        },
        "receiver": {
            "model": "kalman",
            "gain": 0.1,
            "goal": [40.0, 40.0],
            "start": [20.0, 60.0],
            "process_noise": 0.05,
        },
        "producer": {"policy": "none"},
        "run": {"tolerance": 1e-9, "max_stages": 2, "seed": 0},
    }
    scenario = scenario_from_dict(data, warn=False)
    ours = simulate(scenario, engine="compiled")
    ref = simulate(scenario, engine="reference")
    assert ref.outcome == ours.outcome == "numerical"
    assert "precision lost" in ref.reason and ref.reason == ours.reason
    # 1e30 is known to 16 eps 1e30 = 3.6e15; the noise std 1e-9 is far below it.
    assert f"{16 * np.finfo(float).eps * 1e30:.3g}" in ref.reason
    assert np.array_equal(ours.positions, ref.positions)
    _agree(data, note=lambda _: None)
    # The same readings under noise 1e4 times their rounding are resolved: the run goes on.
    data["world"]["noise"]["sigma"] = 1e4 * 16 * np.finfo(float).eps * 1e30 / 1e-3 / 1e3
    resolved = simulate(scenario_from_dict(data, warn=False), engine="reference")
    assert resolved.outcome != "numerical"
