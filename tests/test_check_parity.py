"""``illusion check`` refuses exactly what ``illusion run`` refuses before its first stage
(issue 19: 221 of 600 random scenarios passed ``check`` and were refused by ``run``).

``run``'s load path is taken as the command line runs it, stopped where the loop would start:
:func:`illusion.loop.prepare` (the last step before the first stage) is wrapped so that, once
it has done its work, it raises :class:`_Loaded`. The detectors' calibration by simulation
(minutes of honest runs) is replaced by a stand-in threshold: ``check`` never calibrates; the
stand-in first checks the calibration's cost as the real one does
(:func:`illusion.detectors.calibration.check_calibration`), so those refusals stay real. The
scenario is also handed to :func:`illusion.loop.simulate` directly (the Python API, which
builds the parts itself), with the same stop. One test keeps the real calibration (on fewer
honest stages), so that what only its honest runs show is seen too.
"""

from __future__ import annotations

import copy
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import illusion.detectors.calibration as calibration
import illusion.loop as loop
from illusion.cli import main
from illusion.config.scenario import scenario_from_dict
from illusion.errors import InputError

from .tomlwrite import dumps

TOWERS = [[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]]
START = [20.0, 30.0]
THETA = [[-1.0, 1.0], [-1.0, 1.0]]


class _Loaded(BaseException):
    """Raised where the loop would start: every part was built (not an ``Exception``, so the
    command line's own error handling does not turn it into an exit code)."""


@pytest.fixture
def stop_at_the_loop(monkeypatch):
    """``prepare`` does its work, then the run stops; thresholds by a stand-in."""
    real = loop.prepare

    def prepared(producer, detectors, world):
        real(producer, detectors, world)
        raise _Loaded

    check = calibration.check_calibration

    def stand_in(detector, scenario, **builders):
        check(detector, scenario, **builders)  # what calibrate does before any honest run
        return detector.calibrated(1.0, "stand-in (this test)")

    monkeypatch.setattr(loop, "prepare", prepared)
    monkeypatch.setattr(calibration, "calibrate", stand_in)


def _check(path: Path) -> int:
    return main(["check", str(path)])


def _run_at_load(path: Path, out: Path) -> int | str:
    """``illusion run``'s exit code when it stops before the loop, else ``"loaded"``."""
    try:
        return main(["run", str(path), "--out", str(out), "--quiet"])
    except _Loaded:
        return "loaded"


def _simulate_at_load(data: dict) -> str:
    """``"refused"`` (an InputError) or ``"loaded"`` from :func:`illusion.loop.simulate`."""
    try:
        scenario = scenario_from_dict(copy.deepcopy(data), warn=False)
        loop.simulate(scenario)
    except InputError:
        return "refused"
    except _Loaded:
        return "loaded"
    raise AssertionError("simulate ran past the point where the loop starts")


# --- by hand: each case of the issue ---------------------------------------------------------

BASE_MPC = {
    "name": "parity",
    "towers": {"positions": TOWERS, "calibration": [1.0, 1.0, 1.0]},
    "receiver": {
        "model": "advanced",
        "gain": 0.3,
        "goal": [40.0, 40.0],
        "start": START,
        "disturbance": THETA,
    },
    "producer": {"policy": "mpc", "goal": [0.0, 0.0], "horizon": 10},
    "run": {"tolerance": 0.005, "max_stages": 50},
}
BASE_STEALTH = {
    "name": "parity",
    "towers": {"positions": TOWERS, "calibration": [1.0, 1.0, 1.0]},
    "world": {"noise": {"kind": "log-normal", "sigma_db": 0.5}, "motion_noise": 0.2},
    "receiver": {
        "model": "kalman",
        "gain": 0.1,
        "goal": [30.0, 30.0],
        "start": START,
        "process_noise": 0.2,
    },
    "producer": {"policy": "stealth", "goal": [36.0, 30.0], "horizon": 20},
    "detectors": [{"kind": "chi-square", "false_alarm": 1e-3}],
    "run": {"tolerance": 0.1, "max_stages": 50},
}


def _with(base: dict, **sections) -> dict:
    data = copy.deepcopy(base)
    for section, fields in sections.items():
        if isinstance(fields, dict):
            data[section].update(fields)
        else:
            data[section] = fields
    return data


# (what the issue names, the scenario, the field run refuses, the start of run's message)
BY_HAND = [
    (
        "chi-square without a filter",
        _with(BASE_MPC, detectors=[{"kind": "chi-square", "false_alarm": 1e-3}]),
        "detectors.0.kind",
        "the 'chi-square' detector tests a Kalman filter's innovation",
    ),
    (
        "window without a filter",
        _with(BASE_MPC, detectors=[{"kind": "window", "false_alarm": 1e-3}]),
        "detectors.0.kind",
        "the 'window' detector tests a Kalman filter's innovation",
    ),
    (
        "cusum without a filter",
        _with(BASE_MPC, detectors=[{"kind": "cusum", "false_alarm": 1e-3}]),
        "detectors.0.kind",
        "the 'cusum' detector tests a Kalman filter's innovation",
    ),
    (
        "residual without noise",
        _with(BASE_MPC, detectors=[{"kind": "residual", "false_alarm": 1e-3}]),
        "detectors.0.kind",
        "the residual detector weighs the readings by the receiver's noise model",
    ),
    (
        "gate with false_alarm",
        _with(BASE_MPC, detectors=[{"kind": "gate", "false_alarm": 1e-3}]),
        "detectors.0.false_alarm",
        "the gate is a deterministic test",
    ),
    (
        "gate with min > max",
        _with(BASE_MPC, detectors=[{"kind": "gate", "disturbance": [[1.0, -1.0], [-1, 1]]}]),
        "detectors.0.disturbance",
        "Theta needs min <= max on each axis",
    ),
    (
        "gate without disturbance on a receiver without a gate",
        _with(
            BASE_MPC,
            receiver={"model": "simple", "disturbance": None},
            producer={"policy": "lqr", "horizon": None},
            detectors=[{"kind": "gate"}],
        ),
        "detectors.0.disturbance",
        "the 'simple' receiver has no gate",
    ),
    (
        "cusum false_alarm below 1e-4",
        _with(BASE_STEALTH, detectors=[{"kind": "cusum", "false_alarm": 1e-5}]),
        "detectors.0.false_alarm",
        "a 'cusum' threshold is calibrated by simulation",
    ),
    (
        "stealth against a receiver without a filter",
        _with(BASE_MPC, producer={"policy": "stealth"}),
        "producer.policy",
        "the stealth producer steers a filter's belief",
    ),
    (
        "stealth with horizon > 200",
        _with(BASE_STEALTH, producer={"horizon": 201}),
        "producer.horizon",
        "at most 200 for the stealth producer, got 201",
    ),
    (
        "stealth with solver = riccati",
        _with(BASE_STEALTH, producer={"solver": "riccati"}),
        "producer.solver",
        "the stealth producer's constraints (an ellipse's polygon) are not a box",
    ),
    (
        "a reference with solver = riccati",
        _with(
            BASE_MPC,
            producer={
                "solver": "riccati",
                "reference": [START, [10.0, 10.0], [0.0, 0.0]],
                "goal": None,
            },
        ),
        "producer.solver",
        "tracking a reference uses a condensed QP",
    ),
]


def _drop_none(data: dict) -> dict:
    out = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out[key] = {k: v for k, v in value.items() if v is not None}
        elif value is not None:
            out[key] = value
    return out


@pytest.mark.parametrize(("what", "data", "field", "start"), BY_HAND, ids=[c[0] for c in BY_HAND])
def test_check_refuses_what_run_refuses_with_the_same_line(
    what, data, field, start, tmp_path, capsys
):
    path = tmp_path / "s.toml"
    path.write_text(dumps(_drop_none(data)))
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    run_err = capsys.readouterr().err
    assert run_err.startswith(f"error: {path}: {field}: {start}"), run_err
    assert _check(path) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == run_err  # the same one line
    assert not (tmp_path / "out" / "run.json").exists()


@pytest.mark.parametrize("package", ["osqp", "cvxopt"])
def test_check_refuses_a_missing_back_end_as_run_does(package, tmp_path, capsys, monkeypatch):
    # A package that is not installed: its import fails (None in sys.modules halts it).
    monkeypatch.setitem(sys.modules, package, None)
    path = tmp_path / "s.toml"
    path.write_text(dumps(_drop_none(_with(BASE_MPC, producer={"solver": package}))))
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    run_err = capsys.readouterr().err
    assert run_err.startswith(
        f"error: {path}: producer.solver: solver '{package}' needs the package '{package}': "
        f"pip install illusion[{package}]"
    ), run_err
    assert _check(path) == 2
    assert capsys.readouterr().err == run_err


def test_check_accepts_every_shipped_scenario(capsys):
    # Every shipped scenario runs: check says ok (it builds the parts, calibrates nothing).
    from illusion.config.scenario import shipped_scenarios

    for name in shipped_scenarios():
        assert main(["check", name]) == 0, capsys.readouterr().err


# --- a calibration that really runs ----------------------------------------------------------


def _honest_cusum(gain: float) -> dict:
    """noise-lqr-vs-kalman with ``receiver.gain = gain``, honest towers and a CUSUM at
    false_alarm = 0.01 (calibrated by simulation; the review's reproducer of issue 19)."""
    from illusion.config.scenario import load_scenario

    data = load_scenario("noise-lqr-vs-kalman").applied_dict()
    data["receiver"] = {k: v for k, v in data["receiver"].items() if v is not None}
    data["receiver"]["gain"] = gain
    data["producer"] = {"policy": "none", "goal": [0.0, 0.0]}
    data["world"] = {k: v for k, v in data["world"].items() if v is not None}
    data["run"] = {k: v for k, v in data["run"].items() if v is not None}
    data["detectors"] = [{"kind": "cusum", "false_alarm": 0.01}]
    return data


@pytest.mark.usefixtures("own_calibration_cache")
@pytest.mark.parametrize(
    ("gain", "checked", "ran"),
    [
        (0.3, 0, "loaded"),  # stable: calibrated, and the loop starts
        (2.5, 0, 1),  # |1 - K_r| = 1.5: the pilot's 20 stages are made, the runs end early
        (10.0, 2, 2),  # |1 - K_r| = 9: run 0 leaves the scene within the pilot's stages
    ],
)
def test_a_calibration_that_really_runs_agrees_with_check(
    gain, checked, ran, tmp_path, capsys, monkeypatch
):
    """Issue 19 (review): ``check`` passed what ``run`` refused with exit 2 when its honest
    runs ended too early. Not stubbed here: the calibration runs for real, on fewer honest
    stages (``CALIBRATION_ALARMS = 20``: 2,000 tested stages at false_alarm = 0.01, three
    runs of 1000), and the run stops where the loop would start. ``check`` exits 2 exactly
    when ``run`` does, with the same line; what only the honest runs show is ``run``'s exit 1,
    one line, a NumericalError's."""
    monkeypatch.setattr(calibration, "CALIBRATION_ALARMS", 20)
    calibrated = []
    real = loop.prepare

    def prepared(producer, detectors, world):
        real(producer, detectors, world)
        calibrated.extend(d.calibration for d in detectors)
        raise _Loaded

    monkeypatch.setattr(loop, "prepare", prepared)
    path = tmp_path / "s.toml"
    path.write_text(dumps(_honest_cusum(gain)))
    assert _check(path) == checked
    check_err = capsys.readouterr().err
    assert _run_at_load(path, tmp_path / "out") == ran
    run_err = capsys.readouterr().err
    assert not (tmp_path / "out" / "run.json").exists()
    if ran == "loaded":
        assert check_err == run_err == "" and calibrated == ["simulation (3 runs, 2997 stages)"]
    elif ran == 2:
        assert run_err == check_err and run_err.startswith(f"error: {path}: detectors.0.kind: ")
        assert "run 0 ends within the first 20 counted before calibrating" in run_err
    else:
        assert check_err == "" and run_err.count("\n") == 1, run_err
        assert run_err.startswith(
            "error: the calibration could not be carried out: the 'cusum' detector 'cusum': "
            "16 honest runs of 1000 stages gave "
        ), run_err


# --- random scenarios of every part ----------------------------------------------------------

FALSE_ALARMS = st.sampled_from([None, 1e-3, 1e-3, 0.05, 1e-5])
#: Theta: mostly valid, sometimes min > max.
THETAS = st.sampled_from([THETA, THETA, [[-0.5, 0.5], [-2.0, 2.0]], [[1.0, -1.0], [-1.0, 1.0]]])
MODELS = ("simple", "advanced", "motion-aware", "least-squares", "kalman", "set-valued")
#: What a part usually meets (a coherent scene); each test case strays from it now and then.
NOISE_FOR = {"least-squares": "log-normal", "kalman": "log-normal", "set-valued": "bounded"}
POLICIES_FOR = {
    "simple": ("lqr", "mpc", "none"),
    "advanced": ("lqr", "mpc", "none"),
    "motion-aware": ("mpc", "lqr"),
    "least-squares": ("lqr", "mpc", "none"),
    "kalman": ("stealth", "mpc", "lqr", "none"),
    "set-valued": ("lqr", "mpc", "none"),
}
DETECTORS_FOR = {
    "kalman": ("chi-square", "window", "cusum", "residual", "gate"),
    "least-squares": ("residual", "gate"),
    "set-valued": ("residual", "gate"),
}


def _stray(draw) -> bool:
    """Now and then (1 in 6) a part ignores what the others are: invalid combinations."""
    return draw(st.integers(0, 5)) == 0


@st.composite
def _noise(draw, kind: str | None = None) -> dict:
    if kind is None:
        kind = draw(st.sampled_from(["none", "log-normal", "gaussian", "bounded"]))
    key = {"log-normal": "sigma_db", "gaussian": "sigma", "bounded": "bound"}.get(kind)
    values = [0.01, 0.3, 2.0] if kind != "bounded" else [0.01, 0.3, 0.3, 2.0]  # 2: > 1, refused
    return {"kind": kind} if key is None else {"kind": kind, key: draw(st.sampled_from(values))}


@st.composite
def _law(draw, section: dict) -> None:
    law = draw(st.sampled_from(["calibrated", "free-space", "log-distance"]))
    section["law"] = law
    if law == "log-distance" or _stray(draw):
        if draw(st.booleans()):
            section["exponent"] = draw(st.sampled_from([1.5, 2.0, 3.0]))
        if draw(st.booleans()):
            section["reference_distance"] = draw(st.sampled_from([0.5, 1.0]))


@st.composite
def _receiver(draw, model: str) -> dict:
    rx = {
        "model": model,
        "gain": draw(st.sampled_from([0.3, -0.3, 0.1, 1.5])),
        "goal": [40.0, 40.0],
        "start": START,
    }
    gated = model in ("advanced", "motion-aware")
    if (
        (gated and not _stray(draw))
        or (model == "set-valued" and draw(st.booleans()))
        or (_stray(draw))
    ):
        rx["disturbance"] = draw(THETAS)
    if model in ("least-squares", "kalman") and draw(st.booleans()):
        rx["alpha"] = draw(st.sampled_from([1e-3, 0.05]))
    if (model == "kalman") != _stray(draw):
        rx["process_noise"] = draw(st.sampled_from([0.05, 0.2, 1.0]))
    if model == "set-valued" and draw(st.booleans()):
        rx["resolution"] = draw(st.sampled_from([1e-3, 0.01, 0.05]))
    if draw(st.integers(0, 3)) == 0:
        draw(_law(rx))
    if draw(st.integers(0, 3)) == 0:
        rx["noise"] = draw(_noise(None if _stray(draw) else NOISE_FOR.get(model, "none")))
    return rx


@st.composite
def _producer(draw, model: str) -> dict:
    policy = draw(
        st.sampled_from(("lqr", "mpc", "none", "stealth") if _stray(draw) else POLICIES_FOR[model])
    )
    px: dict = {"policy": policy, "goal": [0.0, 0.0]}
    if policy in ("mpc", "stealth") or _stray(draw):
        px["horizon"] = draw(st.sampled_from([0, 5, 10, 10, 201]))
        px["solver"] = draw(st.sampled_from(["auto", "auto", "riccati", "daqp", "osqp", "cvxopt"]))
    if policy in ("lqr", "mpc") and draw(st.integers(0, 3)) == 0:
        px["reference"] = [START, [10.0, 15.0], [0.0, 0.0]]
        del px["goal"]
    if (policy in ("mpc", "none") and draw(st.integers(0, 3)) == 0) or _stray(draw):
        limits = [{"max": 5.0, "rate": 0.5}, {"min": 0.5}, {"max": 2.0}, {"rate": 0.1}]
        px["limits"] = draw(st.sampled_from(limits))
    if (model == "kalman" and draw(st.integers(0, 2)) == 0) or _stray(draw):
        sights = [
            {"kind": "noisy", "sigma": 0.1},
            {"kind": "noisy", "sigma": 0.5, "motion_noise": 0.1},
            {"kind": "omniscient"},
        ]
        px["observation"] = draw(st.sampled_from(sights))
    if policy == "stealth" and draw(st.booleans()):
        px["alarm_budget"] = draw(st.sampled_from([1.0, 2.0, 10.0]))
    return px


@st.composite
def _detector(draw, model: str) -> dict:
    kinds = ("chi-square", "window", "cusum", "residual", "gate")
    kind = draw(st.sampled_from(kinds if _stray(draw) else DETECTORS_FOR.get(model, ("gate",))))
    d: dict = {"kind": kind}
    alpha = draw(FALSE_ALARMS if kind != "gate" else st.sampled_from([None, None, 1e-3]))
    if alpha is not None:
        d["false_alarm"] = alpha
    if kind == "window" and draw(st.booleans()):
        d["window"] = draw(st.sampled_from([1, 5, 20]))
    if kind == "cusum" and draw(st.booleans()):
        d["drift"] = draw(st.sampled_from([0.0, 1.0, 3.0]))
    if kind == "residual" and draw(st.booleans()):
        d["calibrate"] = draw(st.booleans())
    if kind == "gate" and (model not in ("advanced", "motion-aware") or draw(st.booleans())):
        if not _stray(draw):
            d["disturbance"] = draw(THETAS)
    if kind == "gate" and draw(st.integers(0, 3)) == 0:
        d["motion"] = draw(st.sampled_from([0, 1]))
    return d


@st.composite
def scenarios(draw) -> dict:
    """A scenario of every part: each receiver model, law, noise kind, policy, observation,
    limits, reference and detector kind with their options, mostly coherent, sometimes not."""
    model = draw(st.sampled_from(MODELS))
    data = {
        "name": "parity",
        "towers": {"positions": TOWERS, "calibration": [1.0, 1.0, 1.0]},
        "receiver": draw(_receiver(model)),
        "producer": draw(_producer(model)),
        "run": {"tolerance": draw(st.sampled_from([0.005, 0.1])), "max_stages": 50},
    }
    world: dict = {}
    if (model in NOISE_FOR and not _stray(draw)) or draw(st.integers(0, 3)) == 0:
        world["noise"] = draw(_noise(None if _stray(draw) else NOISE_FOR.get(model, "none")))
    if draw(st.integers(0, 3)) == 0:
        world["motion_noise"] = draw(st.sampled_from([0.0, 0.2]))
    if draw(st.integers(0, 3)) == 0:
        draw(_law(world))
    if draw(st.integers(0, 5)) == 0:
        world["calibration"] = [1.0, 1.2, 0.9]
    if world:
        data["world"] = world
    detectors = draw(st.lists(_detector(model), max_size=2))
    for i, d in enumerate(detectors):
        d["name"] = f"d{i}"
    if detectors:
        data["detectors"] = detectors
    return data


@settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=scenarios(), missing=st.sampled_from([None, None, None, "osqp", "cvxopt"]))
def test_check_exits_2_if_and_only_if_run_exits_2_at_load(
    data, missing, stop_at_the_loop, monkeypatch, capsys
):
    with monkeypatch.context() as patch, tempfile.TemporaryDirectory() as folder:
        if missing is not None:
            patch.setitem(sys.modules, missing, None)
        path = Path(folder) / "s.toml"
        path.write_text(dumps(data))
        checked = _check(path)
        check_err = capsys.readouterr().err
        ran = _run_at_load(path, Path(folder) / "out")
        run_err = capsys.readouterr().err
        simulated = _simulate_at_load(data) if checked != 2 or ran != 2 else "refused"
    event("check ok" if checked == 0 else "check: " + check_err.splitlines()[-1].split(": ")[2])
    assert checked in (0, 2), check_err
    assert ran in (2, "loaded"), run_err
    assert (checked == 2) == (ran == 2), (check_err, run_err)
    assert (checked == 2) == (simulated == "refused"), (check_err, simulated)
    if checked == 2:
        # The same line; the warnings of a file `check` loads precede it in both.
        assert check_err.splitlines()[-1] == run_err.splitlines()[-1]
