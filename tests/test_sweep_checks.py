"""Sweeps refused before any case runs (bad grid values, whole tables, names, ``--out ""``),
and Ctrl-C at any moment of a pool sweep: exit 130, no worker traceback."""

from __future__ import annotations

import copy
import math
import os
import signal
import subprocess
import sys
import time

import pytest

from illusion.cli import main
from illusion.errors import (
    IllusionError,
    InfeasibleError,
    NumericalError,
    ScenarioError,
    UsageError,
)
from illusion.sweeps import spec
from illusion.sweeps.command import load_sweep, run_case, sweep_from_dict

from .conftest import PAPER_LQR, SCENARIOS
from .test_sweep import write_sweep
from .tomlwrite import dumps

START = {"low": [-20.0, -20.0], "high": [60.0, 60.0]}


@pytest.mark.parametrize(
    ("grid", "where", "message"),
    [
        (
            {"receiver.gain": [0.3, "x"]},
            'grid."receiver.gain".1',
            'must be a number, not a string "x"',
        ),
        (
            {"receiver.gain": [0.3, 0]},
            'grid."receiver.gain".1',
            "K_r = 0 makes (A, B) uncontrollable",
        ),
        ({"receiver.gain": [{"a": 1.0}, 0.3]}, 'grid."receiver.gain".0', "must be a number"),
        (
            {"receiver.gain": [0.3], "run.tolerance": [0.01, 0.02, -1.0]},
            'grid."run.tolerance".2',
            "greater than 0",
        ),
        ({"receiver.start": [[1.0, 2.0], [3.0, "y"]]}, 'grid."receiver.start".1.1', "number"),
        (
            {"receiver": [{"gain": 0.3}]},
            "grid.receiver",
            "'receiver' is a table, not a field; vary its fields instead (receiver.model, ",
        ),
    ],
)
def test_bad_grid_value_is_refused_before_running(tmp_path, capsys, grid, where, message):
    file = write_sweep(tmp_path, {"seed": 1, "grid": grid})
    with pytest.raises(ScenarioError) as info:
        load_sweep(file)
    assert info.value.path == where and message in info.value.message
    out = tmp_path / "out"
    assert main(["sweep", str(file), "--out", str(out), "--workers", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {file}: {where}: ") and message in err
    assert err.count("\n") == 1 and not out.exists()  # nothing ran, nothing written


def test_values_valid_together_are_not_refused_alone(tmp_path):
    # 'advanced' needs Theta, which another grid field gives: valid at every grid point.
    grid = {"receiver.model": ["simple", "advanced"]}
    grid["receiver.disturbance"] = [[[-1.0, 1.0], [-1.0, 1.0]]]
    assert len(load_sweep(write_sweep(tmp_path, {"grid": grid}))) == 2
    # Without it the point ('advanced', base Theta = none) is refused, naming the point.
    del grid["receiver.disturbance"]
    grid["run.tolerance"] = [0.01, 0.02]
    with pytest.raises(ScenarioError) as info:
        load_sweep(write_sweep(tmp_path / "bad", {"grid": grid}))
    assert info.value.path == 'grid."receiver.model".1 with grid."run.tolerance".0'
    assert info.value.message.startswith("receiver.disturbance: the 'advanced' receiver model")


def test_a_whole_table_cannot_be_drawn_either(tmp_path):
    file = write_sweep(tmp_path, {"seed": 1, "random": {"n": 2, "run": {"low": 0, "high": 1}}})
    with pytest.raises(ScenarioError, match="'run' is a table, not a field") as info:
        load_sweep(file)
    assert info.value.path == "random.run"


def test_invalid_combination_of_valid_values_names_the_point(tmp_path):
    # Each value is valid alone (the base is LQR with 1000 stages); an MPC producer must have
    # (horizon + 1) x max_stages <= 2e6: 1001 x 5000 is refused, every other point is not.
    grid = {"producer.policy": ["mpc"], "producer.horizon": [10, 1000]}
    grid["run.max_stages"] = [10, 5000]
    file = write_sweep(tmp_path, {"grid": grid})
    with pytest.raises(ScenarioError) as info:
        load_sweep(file)
    assert info.value.path == (
        'grid."producer.policy".0 with grid."producer.horizon".1 with grid."run.max_stages".1'
    )
    limit = 2_000_000 // 5000 - 1
    assert info.value.message.startswith(f"producer.horizon: at most {limit} with max_stages")
    grid["run.max_stages"] = [10, 1000]  # 1001 x 1000 <= 2e6: every point is valid
    assert len(load_sweep(write_sweep(tmp_path / "ok", {"grid": grid}))) == 4


def test_random_draws_decide_with_a_random_table(tmp_path):
    # The centre of gain's box is 0 (invalid), its corners -1 and 1 are not: the grid points
    # are valid and the sweep loads; a draw is invalid only where it is itself (never here).
    spec_ = {"seed": 1, "grid": {"run.tolerance": [0.01, 0.02]}}
    spec_["random"] = {"n": 3, "receiver.gain": {"low": -1.0, "high": 1.0}}
    assert len(load_sweep(write_sweep(tmp_path, spec_))) == 6
    # A grid value that is invalid whatever the draws is refused.
    spec_["grid"] = {"run.tolerance": [0.01, -0.02]}
    with pytest.raises(ScenarioError) as info:
        load_sweep(write_sweep(tmp_path / "bad", spec_))
    assert info.value.path == 'grid."run.tolerance".1'
    # A box whose every corner is invalid stays a sweep of failed rows (draws are not refused).
    spec_ = {"seed": 1, "grid": {"receiver.gain": [0.3]}}
    spec_["random"] = {"n": 2, "run.tolerance": {"low": -2.0, "high": -1.0}}
    sweep = load_sweep(write_sweep(tmp_path / "draws", spec_))
    assert run_case(sweep, 0)[-3].startswith("invalid scenario: run.tolerance: ")


def test_a_big_grid_checks_each_value_once_not_every_point(monkeypatch):
    # 100 x 100 = 10,000 points: more than MAX_CHECKED_POINTS, so each of the 200 values is
    # validated with the other field at its first value (199 points through point 0, not
    # every point); count the validations to see it.
    calls = []
    real = spec.scenario_from_dict
    monkeypatch.setattr(
        spec, "scenario_from_dict", lambda *a, **k: calls.append(1) or real(*a, **k)
    )
    gains = [0.1 + 0.008 * k for k in range(100)]
    goals = [[float(k), 0.0] for k in range(100)]
    data = {"scenario": "paper-lqr", "grid": {"receiver.gain": gains, "producer.goal": goals}}
    sweep = sweep_from_dict(data)
    assert len(sweep) == 10_000 and len(calls) == 100 + 99
    # A small grid has every point validated, once: 4 + 3 points through point 0, then the
    # other 3 x 3.
    calls.clear()
    data["grid"] = {"receiver.gain": gains[:4], "producer.goal": goals[:4]}
    sweep_from_dict(data)
    assert len(calls) == 4 + 3 + 3 * 3


# --- the work of the checks, and what they let through (review of issue 19) -------------------


def _noise_naive_with(detectors) -> dict:
    """noise-naive (a three-tower Kalman receiver, 0.5 dB shadowing) with ``detectors``."""
    from illusion.config.scenario import load_scenario

    data = load_scenario("noise-naive").applied_dict()
    data = {
        k: ({kk: vv for kk, vv in v.items() if vv is not None} if isinstance(v, dict) else v)
        for k, v in data.items()
    }
    data["detectors"] = detectors
    return data


def test_the_parts_built_before_a_sweep_are_bounded_by_their_counted_work(tmp_path, monkeypatch):
    """Review of issue 19: every grid point built its parts, and with them the calibration's
    20-stage pilot of each new honest key (a CUSUM: 2-17 ms a point; a calibrated residual:
    50 ms), so 5,000 points over ``receiver.process_noise`` took minutes before any case ran.
    Now every point's schema is validated, and parts are built while their counted work
    (BUILD_EVALUATIONS each, plus the pilot's evaluations) is within MAX_CHECK_EVALUATIONS;
    the values through grid point 0 first, the k-th of every field before the (k+1)-th."""
    from illusion.detectors import calibration

    monkeypatch.setenv("ILLUSION_CACHE", str(tmp_path / "cache"))
    calibration.clear_cache()
    budget = 2000.0
    monkeypatch.setattr(spec, "MAX_CHECK_EVALUATIONS", budget)
    before = calibration.pilot_evaluations()  # what this process's pilots did so far
    validated, built, pilots = [], [], []
    real_schema = spec.scenario_from_dict
    monkeypatch.setattr(
        spec, "scenario_from_dict", lambda *a, **k: validated.append(1) or real_schema(*a, **k)
    )
    import illusion.config.build as build

    real_build = build.build_parts

    def counted_build(scenario, **kwargs):
        built.append((scenario.receiver.options["process_noise"], scenario.world.motion_noise))
        return real_build(scenario, **kwargs)

    monkeypatch.setattr(build, "build_parts", counted_build)
    real_run = calibration._run

    def counted_run(*args, **kwargs):
        pilots.append(args[2])
        return real_run(*args, **kwargs)

    monkeypatch.setattr(calibration, "_run", counted_run)
    q = [0.05 + 0.001 * i for i in range(30)]
    m = [0.05 + 0.001 * i for i in range(20)]
    base = _noise_naive_with([{"kind": "cusum", "false_alarm": 0.01}])
    file = write_sweep(
        tmp_path, {"grid": {"receiver.process_noise": q, "world.motion_noise": m}}, base
    )
    assert len(load_sweep(file)) == 600
    assert len(validated) == 600  # every point's schema, once
    # Each build is a new honest key, so a new pilot of 20 stages, each at least one stage's
    # work and one evaluation of the law: over 40 evaluations, over 80 with the build's 40.
    assert set(pilots) == {calibration.PILOT_STAGES} and len(pilots) == len(built)
    assert 5 < len(built) <= budget // (spec.BUILD_EVALUATIONS + 40) + 1, len(built)
    # Through grid point 0, the first values of both fields before the later ones.
    assert built[:5] == [(q[0], m[0]), (q[1], m[0]), (q[0], m[1]), (q[2], m[0]), (q[0], m[2])]
    # The budget ran out at the last point built: before it, less than the budget was spent.
    work = len(built) * spec.BUILD_EVALUATIONS + calibration.pilot_evaluations() - before
    last = spec.BUILD_EVALUATIONS + 20 * 10  # a pilot: far below 10 evaluations a stage
    assert work >= budget > work - last, (work, len(built))
    # Without the bound (a smaller grid) every point is built, each with its own pilot.
    calibration.clear_cache()
    built.clear()
    pilots.clear()
    monkeypatch.setattr(spec, "MAX_CHECK_EVALUATIONS", math.inf)
    load_sweep(
        write_sweep(
            tmp_path / "all",
            {"grid": {"receiver.process_noise": q[:6], "world.motion_noise": m[:5]}},
            base,
        )
    )
    assert len(built) == len(pilots) == 30


def test_a_bad_value_past_the_budget_is_still_refused_by_the_schema(tmp_path, monkeypatch):
    monkeypatch.setattr(spec, "MAX_CHECK_EVALUATIONS", 0.0)  # one point's parts, no more
    q = [0.05 + 0.001 * i for i in range(10)] + ["x"]
    base = _noise_naive_with([{"kind": "chi-square", "false_alarm": 0.01}])
    with pytest.raises(ScenarioError) as info:
        load_sweep(write_sweep(tmp_path, {"grid": {"receiver.process_noise": q}}, base))
    assert info.value.path == 'grid."receiver.process_noise".10'


@pytest.mark.parametrize(
    ("failure", "ran", "refused"),
    [
        (UsageError("a flag this set-up cannot take"), 2, True),
        (NumericalError("no stabilising solution"), 1, False),
        (InfeasibleError("no room to steer"), 1, False),
        (IllusionError("something else"), 1, None),  # neither: raised, not a verdict
    ],
    ids=["usage", "numerical", "infeasible", "other"],
)
def test_a_sweep_refuses_what_run_refuses_when_building_fails(
    failure, ran, refused, tmp_path, capsys, monkeypatch
):
    """Review of issue 19: the checks caught every IllusionError of building as a numerical
    set-up and let the point run, also a UsageError (``run``: exit 2). Now a grid value is
    refused exactly when ``illusion run`` exits 2 on it: a NumericalError (an
    InfeasibleError is one) is a case that runs and fails (``run``: exit 1); any other error
    is not swallowed. The failure is made to happen in building the parts of gain 0.4."""
    import illusion.config.build as build

    real = build.build_parts

    def failing(scenario, **kwargs):
        if scenario.receiver.gain == 0.4:
            raise failure
        return real(scenario, **kwargs)

    monkeypatch.setattr(build, "build_parts", failing)
    file = write_sweep(tmp_path, {"grid": {"receiver.gain": [0.3, 0.4]}})
    if refused is None:
        with pytest.raises(IllusionError, match="something else"):
            load_sweep(file)
    elif refused:
        with pytest.raises(ScenarioError) as info:
            load_sweep(file)
        assert info.value.path == 'grid."receiver.gain".1'
        assert info.value.message == failure.line()
    else:
        assert len(load_sweep(file)) == 2
    base = copy.deepcopy(PAPER_LQR)
    base["receiver"]["gain"] = 0.4
    one = tmp_path / "one.toml"
    one.write_text(dumps(base))
    assert main(["run", str(one), "--out", str(tmp_path / "o"), "--quiet"]) == ran
    assert capsys.readouterr().err.endswith(f"{failure}\n")


def test_base_scenario_by_shipped_name(tmp_path):
    file = tmp_path / "s.toml"
    file.write_text('scenario = "paper-mpc"\n[grid]\n"receiver.gain" = [0.3]\n')
    sweep = load_sweep(file)
    assert sweep.base["name"] == "paper-mpc" and sweep.base["producer"]["policy"] == "mpc"
    assert sweep.scenario_file == "paper-mpc"
    # A local file of that name wins, as for `illusion run`.
    (tmp_path / "paper-mpc").write_text(
        "[towers]\npositions = [[0.0, 0.0], [9.0, 0.0], [0.0, 9.0]]\n"
        "[receiver]\ngain = 0.5\ngoal = [1.0, 1.0]\n"
        "start = [2.0, 2.0]\n"
    )
    local = load_sweep(file)
    assert local.base["receiver"]["gain"] == 0.5 and local.scenario_file == str(
        tmp_path / "paper-mpc"
    )


def test_scenario_name_given_to_sweep(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["sweep", "paper-mpc", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: paper-mpc: no such file; 'paper-mpc' is a shipped scenario")
    assert err.count("\n") == 1 and not (tmp_path / "out").exists()


def test_empty_out_is_refused(tmp_path, capsys, monkeypatch):
    file = write_sweep(tmp_path / "in", {"grid": {"receiver.gain": [0.3]}})
    monkeypatch.chdir(tmp_path)
    assert main(["sweep", str(file), "--out", "", "--workers", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --out: is empty") and err.count("\n") == 1
    assert sorted(os.listdir(tmp_path)) == ["in"]  # nothing written in the current folder
    with pytest.raises(UsageError, match="is empty") as info:
        from illusion.sweeps.command import run_sweep

        run_sweep(load_sweep(file), "", workers=1)
    assert info.value.option == "--out"


@pytest.mark.parametrize("delay", [0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0])
def test_ctrl_c_while_a_pool_sweep_starts(tmp_path, delay):
    """Ctrl-C (SIGINT to the whole process group, as a terminal sends it) ``delay`` seconds
    after the sweep's folder is made, i.e. while the pool's workers are still importing numpy
    and scipy or are running: exit 130, the 'interrupted' line, and no traceback. (Enough
    cases that the compiled loop is still running them at the last delay.)"""
    file = write_sweep(tmp_path, {"seed": 7, "random": {"n": 10000, "receiver.start": START}})
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "illusion.cli", "sweep", str(file), "--out", str(out)]
    proc = subprocess.Popen(
        [*cmd, "--workers", "2"],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,  # bytes: text mode would read the bar's "\r" as newlines
    )
    deadline = time.monotonic() + 60
    while not (out / "results.csv").exists() and proc.poll() is None:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    time.sleep(delay)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
    try:
        err = proc.communicate(timeout=60)[1].decode("utf-8", "replace")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    if proc.returncode == 0:  # finished before the signal (a fast machine): nothing to see
        return
    assert proc.returncode == 130, err
    # At most the progress bar (redrawn with carriage returns) and the 'interrupted' line.
    assert "Traceback" not in err and err.count("\n") <= 2, err
    assert "interrupted; rerun the same command to resume" in err.split("\n")[-2]


def test_ctrl_c_after_the_work_is_done_does_not_kill_the_process():
    """A Ctrl-C that comes once the command's work is done (here: while Python shuts down,
    where a sweep's pool threads are joined) leaves the command's own exit code and no line;
    after a sweep had written everything it once killed the process by SIGINT (-2)."""
    code = (
        "import atexit, os, signal, time\n"
        "import illusion.cli.app as app\n"
        "def late():\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n"
        "    time.sleep(0.2)\n"
        "atexit.register(late)\n"
        "app.main = lambda argv=None: 3\n"
        "app.entry()\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 3 and done.stderr == "", done
    # Without it (a plain ``raise SystemExit(main())``) the same Ctrl-C is a traceback.
    plain = code.replace("app.entry()", "raise SystemExit(app.main())")
    before = subprocess.run([sys.executable, "-c", plain], capture_output=True, text=True)
    assert "KeyboardInterrupt" in before.stderr


def test_ctrl_c_turned_into_a_library_error_is_still_a_stop(tmp_path, capsys, monkeypatch):
    """A Ctrl-C that a library converts into an error of its own (matplotlib drawing the
    figures once said "ValueError: Invalid bounding box") ends as the stop it was: exit 130
    and the resume line, not an internal error."""
    file = write_sweep(tmp_path, {"grid": {"receiver.gain": [0.3]}})

    def interrupted_in_a_library(*args, **kwargs):
        try:
            os.kill(os.getpid(), signal.SIGINT)  # the handler raises KeyboardInterrupt here
            time.sleep(1.0)
        except KeyboardInterrupt:
            raise ValueError("Invalid bounding box") from None
        raise AssertionError("SIGINT was not delivered")

    monkeypatch.setattr("illusion.sweeps.command.run_sweep", interrupted_in_a_library)
    out = tmp_path / "out"
    assert main(["sweep", str(file), "--out", str(out), "--workers", "1", "--quiet"]) == 130
    err = capsys.readouterr().err
    assert err == f"interrupted; rerun the same command to resume ({out})\n"
    # Without a signal the same error is what it is: the CLI's internal-error line, exit 1.
    monkeypatch.setattr(
        "illusion.sweeps.command.run_sweep",
        lambda *a, **k: (_ for _ in ()).throw(ValueError("Invalid bounding box")),
    )
    assert main(["sweep", str(file), "--out", str(out), "--workers", "1", "--quiet"]) == 1
    assert "internal error: ValueError: Invalid bounding box" in capsys.readouterr().err


# --- grid values that `illusion run` refuses once the parts are built (issue 19) ----------

STEALTH = {
    "name": "stealth",
    "towers": {"positions": [[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]]},
    "world": {"noise": {"kind": "log-normal", "sigma_db": 0.5}, "motion_noise": 0.2},
    "receiver": {
        "model": "kalman",
        "gain": 0.1,
        "goal": [30.0, 30.0],
        "start": [20.0, 30.0],
        "process_noise": 0.2,
    },
    "producer": {"policy": "stealth", "goal": [36.0, 30.0], "horizon": 20},
    "detectors": [{"kind": "cusum", "false_alarm": 1e-3}],
    "run": {"tolerance": 0.1, "max_stages": 50},
}


@pytest.mark.parametrize(
    ("grid", "where", "message"),
    [
        (
            {"producer.horizon": [20, 201]},
            'grid."producer.horizon".1',
            "at most 200 for the stealth producer, got 201",
        ),
        (
            {"producer.solver": ["auto", "riccati"]},
            'grid."producer.solver".1',
            "the stealth producer's constraints (an ellipse's polygon) are not a box",
        ),
        (
            {"detectors.0.false_alarm": [1e-3, 1e-5]},
            'grid."detectors.0.false_alarm".1',
            "a 'cusum' threshold is calibrated by simulation on 100 / false_alarm honest stages",
        ),
        (
            {"receiver.model": ["kalman", "least-squares"]},
            'grid."receiver.model".1',
            "producer.policy: the stealth producer steers a filter's belief; the "
            "'least-squares' receiver has none",
        ),
    ],
)
def test_grid_value_run_refuses_is_refused_before_any_case(
    tmp_path, capsys, monkeypatch, grid, where, message
):
    ran = []
    monkeypatch.setattr("illusion.loop.simulate", lambda *a, **k: ran.append(1))
    file = write_sweep(tmp_path, {"seed": 1, "grid": grid}, STEALTH)
    with pytest.raises(ScenarioError) as info:
        load_sweep(file)
    assert info.value.path == where and message in info.value.message, info.value.line()
    out = tmp_path / "out"
    assert main(["sweep", str(file), "--out", str(out), "--workers", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {file}: {where}: ") and message in err, err
    assert err.count("\n") == 1 and not out.exists() and not ran  # nothing ran nor written
    # The same value given in the scenario itself: `run` refuses it before its first stage.
    base = copy.deepcopy(STEALTH)
    for path, values in grid.items():
        spec._set(base, path, values[-1])
    scenario = tmp_path / "one.toml"
    scenario.write_text(dumps(base))
    assert main(["run", str(scenario), "--out", str(tmp_path / "one"), "--quiet"]) == 2
    assert message.split(": ")[-1] in capsys.readouterr().err


def test_a_base_run_refuses_is_refused_with_random_draws_too(tmp_path, capsys):
    # No grid: the base itself is the point. A chi-square test on a receiver without a filter
    # is refused whatever the random starts; the error names the base scenario's field.
    base = {**copy.deepcopy(STEALTH), "detectors": [{"kind": "chi-square", "false_alarm": 1e-3}]}
    base["receiver"] = {"model": "simple", "gain": 0.3, "goal": [40.0, 40.0], "start": [20, 30]}
    base["producer"] = {"policy": "lqr", "goal": [0.0, 0.0]}
    random = {"n": 4, "receiver.start": START}
    file = write_sweep(tmp_path, {"seed": 1, "random": random}, base)
    with pytest.raises(ScenarioError) as info:
        load_sweep(file)
    assert info.value.file == str(tmp_path / "base.toml")
    assert info.value.path == "detectors.0.kind"
    assert "the 'chi-square' detector tests a Kalman filter's innovation" in info.value.message


def test_a_random_field_run_refuses_at_some_draws_is_left_to_the_draws(tmp_path):
    # false_alarm drawn in [1e-5, 1e-3]: below 1e-4 run refuses it, above it does not. The
    # draws decide (failed rows), the sweep is not refused.
    random = {"n": 3, "detectors.0.false_alarm": {"low": 1e-5, "high": 1e-3}}
    sweep = load_sweep(write_sweep(tmp_path, {"seed": 1, "random": random}, STEALTH))
    assert len(sweep) == 3


def test_a_shipped_sweeps_name_runs_that_sweep(tmp_path, monkeypatch):
    """``illusion sweep sight``: a shipped sweep's name (as ``illusion scenarios`` lists it)
    is that file, its base found beside it; a file of that name in the current folder wins."""
    from illusion.sweeps.command import _load_sweep_argument

    shipped = load_sweep(SCENARIOS / "sweeps" / "sight.toml")
    monkeypatch.chdir(tmp_path)
    for name in ("sight", "sweeps/sight", "sight.toml"):
        sweep = _load_sweep_argument(name)
        assert sweep.definition() == shipped.definition() and len(sweep) == 120, name
    own = write_sweep(tmp_path, {"grid": {"receiver.gain": [0.3]}})
    own.rename(tmp_path / "sight")
    assert len(_load_sweep_argument("sight")) == 1
