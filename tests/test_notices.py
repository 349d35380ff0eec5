"""Long waits are announced before they start (a kernel's compilation, a calibration's honest
runs), and a cache folder that cannot be written is one warning, the run going on.

No test is timed: the order of events is recorded (a listener and a kernel or an honest run
that records its own call), never a duration.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from illusion import load_scenario, notices, simulate
from illusion.cli import main
from illusion.config.build import build_detectors, build_receiver
from illusion.config.scenario import scenario_from_dict
from illusion.detectors import calibration

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _fresh_notices():
    """No kernel announced and no folder warned about yet, before and after."""
    notices.forget()
    yield
    notices.forget()


class _Recorder:
    """A numba kernel stand-in that records its call in ``log`` and calls the real one.

    It holds no compiled version (``overloads`` empty) and cannot type its arguments, so
    :func:`illusion.notices.will_compile` says it compiles; its cache is the real kernel's
    (the notice names that folder)."""

    def __init__(self, kernel, log: list, on_call=None) -> None:
        self.kernel = kernel
        self.log = log
        self.overloads: dict = {}
        self._cache = kernel._cache
        self.on_call = on_call

    def __call__(self, *args):
        self.log.append(("kernel", self.on_call() if self.on_call else None))
        return self.kernel(*args)


def _events(log: list):
    def listener(event: notices.Event) -> None:
        log.append((event.phase, event.notice.kind, event.notice.message))

    return listener


# --- the compilation ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("module", "kernel", "scenario", "what"),
    [
        ("fastloop", "_run", "paper-lqr", "compiling the closed loop (the paper's receivers)"),
        (
            "fastnoise",
            "_run_kalman",
            "noise-lqr-vs-kalman",
            "compiling the noisy closed loop (a Kalman receiver)",
        ),
    ],
)
def test_the_compile_notice_comes_before_the_kernel_and_only_once(
    monkeypatch, module, kernel, scenario, what
):
    import importlib

    mod = importlib.import_module(f"illusion.{module}")
    real = getattr(mod, kernel)
    log: list = []
    monkeypatch.setattr(mod, kernel, _Recorder(real, log))
    with notices.listening(_events(log)):
        run = simulate(load_scenario(scenario))
        assert run.engine == "compiled"
        first = list(log)
        simulate(load_scenario(scenario))  # the same process: compiled already, no word
    folder = real._cache.cache_path
    assert [e[:2] for e in first] == [("begin", "compile"), ("kernel", None), ("end", "compile")]
    message = first[0][2]
    assert message.startswith(what) and "once per machine" in message
    assert message.endswith(f"cached in {folder})")
    assert log[3:] == [("kernel", None)]


def test_the_command_line_prints_the_compile_line_before_the_kernel_runs(
    monkeypatch, capsys, tmp_path
):
    from illusion import fastloop

    log: list = []
    seen: list[str] = []

    def stderr_so_far() -> None:
        out = capsys.readouterr()
        seen.append(out.err)  # what the user has been shown when the kernel starts
        sys.stdout.write(out.out)

    monkeypatch.setattr(fastloop, "_run", _Recorder(fastloop._run, log, stderr_so_far))
    assert main(["run", "paper-lqr", "--out", str(tmp_path / "out")]) == 0
    assert len(seen) == 1 and seen[0].splitlines()[0].startswith(
        "compiling the closed loop (the paper's receivers) with numba, once per machine"
    )
    # --quiet: no line
    notices.forget()
    seen.clear()
    capsys.readouterr()  # the first run's bar, closed after the kernel
    assert main(["run", "paper-lqr", "--out", str(tmp_path / "quiet"), "--quiet"]) == 0
    assert seen == [""]
    assert "compiling" not in capsys.readouterr().err


MODULE = """
import numba

@numba.njit(cache=True)
def plus_one(x):
    return x + {step}
"""

PROBE = """
import json, sys
sys.path.insert(0, sys.argv[1])
import probe
from illusion.notices import will_compile
before = will_compile(probe.plus_one, (1.0,))
probe.plus_one(1.0)
after = will_compile(probe.plus_one, (1.0,))
print(json.dumps([before, after, will_compile(probe.plus_one, (1,))]))
"""


def test_will_compile_reads_numbas_own_disk_cache(tmp_path):
    """Against numba itself, in fresh processes: an empty cache compiles; the next process
    loads (no compilation); a changed source compiles again. Within a process, once compiled,
    no more notices (whatever the argument types: the documented limit)."""
    (tmp_path / "probe.py").write_text(MODULE.format(step=1))
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def probe() -> list[bool]:
        done = subprocess.run(
            [sys.executable, "-c", PROBE, str(tmp_path)],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        return json.loads(done.stdout)

    assert probe() == [True, False, False]
    assert any((tmp_path / "cache").rglob("*.nbi"))
    assert probe() == [False, False, False]
    (tmp_path / "probe.py").write_text(MODULE.format(step=2))  # numba's stamp: the contents
    assert probe() == [True, False, False]


def test_will_compile_is_false_once_a_kernel_ran_and_true_for_what_it_cannot_read():
    from illusion import fastloop

    simulate(load_scenario("paper-lqr"))
    assert fastloop._run.overloads
    assert notices.will_compile(fastloop._run, ()) is False

    class Unknown:
        def __init__(self) -> None:
            self.overloads: dict = {}

    assert notices.will_compile(Unknown(), (1.0,)) is True


# --- numba's cache folder ----------------------------------------------------------------------


def _cache_warnings(record) -> list[str]:
    return [str(w.message) for w in record if issubclass(w.category, notices.CacheWarning)]


def test_an_unwritable_numba_cache_dir_is_one_warning_and_the_run_works(tmp_path):
    """``NUMBA_CACHE_DIR`` under a file (no user can write there, root neither): the command
    line says so once and numba caches beside the source; the run is made."""
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(blocker / "numba")}
    done = subprocess.run(
        [sys.executable, "-m", "illusion.cli", "run", "paper-lqr", "--out", str(tmp_path / "o")],
        env=env,
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    warned = [line for line in done.stderr.splitlines() if line.startswith("warning:")]
    assert warned == [
        f"warning: NUMBA_CACHE_DIR {blocker / 'numba'} cannot be written (Not a directory): "
        "numba caches the compiled kernels in the __pycache__ folders beside the package's "
        "sources instead"
    ]
    doc = json.loads((tmp_path / "o" / "run.json").read_text())
    assert doc["stages"] == 31 and doc["outcome"] == "terminated"


def test_no_writable_folder_for_numba_falls_back_to_a_temporary_one_with_one_warning(
    tmp_path, monkeypatch
):
    """Every folder numba would use cannot be written: without the fallback numba refuses to
    decorate a cached kernel (the module would not import); with it, one warning, and the
    kernel compiles and is cached in the temporary folder named."""
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(blocker / "numba"))
    monkeypatch.setattr(numba.config, "CACHE_LOCATOR_CLASSES", "UserProvidedCacheLocator")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker / "cache"))
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()

    def twice(x):
        return 2 * x

    with pytest.raises(RuntimeError, match="cannot cache function"):
        numba.njit(cache=True)(twice)
    source = str(blocker / "module.py")  # beside a file: its __pycache__ cannot be made
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        folder = notices.numba_cache_fallback(source)
        again = notices.numba_cache_fallback(source)
    shared = tmp_path / "tmp" / f"illusion-numba-{os.getuid()}"
    assert Path(folder).parent == shared
    assert again is None  # NUMBA_CACHE_DIR is now that folder: numba's own choice, no word
    (message,) = _cache_warnings(record)
    assert message.startswith(f"no folder for numba's compiled kernels can be written ({blocker}")
    assert f"they are cached in {shared}, until the temporary folder is cleared" in message
    assert numba.config.CACHE_DIR == str(shared)
    kernel = numba.njit(cache=True)(twice)
    assert kernel(21.0) == 42.0 and any(shared.rglob("*.nbi"))


def test_a_writable_numba_cache_is_no_warning(tmp_path, monkeypatch):
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path / "numba"))
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        assert notices.numba_cache_fallback(str(tmp_path / "module.py")) is None
    assert _cache_warnings(record) == []


# --- the calibration ---------------------------------------------------------------------------


def _cusum_scene(false_alarm: float = 0.01):
    d = load_scenario("noise-naive").applied_dict()
    d["detectors"] = [{"kind": "cusum", "false_alarm": false_alarm}]
    d["world"] = {k: v for k, v in d["world"].items() if v is not None}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return scenario_from_dict(d)


@pytest.fixture
def fake_honest_runs(monkeypatch, own_calibration_cache):
    """Honest runs that record their call and return chi-square(3) NIS values (a CUSUM's
    input) at once: the calibration's order of events without its minute."""
    log: list = []
    rng = np.random.default_rng(7)

    def honest(scenario, seed, stages, source, build_receiver, build_world, meter):
        log.append(("run", stages))
        if meter is not None:
            for _ in range(stages):
                meter.end_stage()
        return rng.chisquare(3, stages - 1), None

    monkeypatch.setattr(calibration, "_run", honest)
    return log


def test_the_calibration_notice_comes_before_its_first_honest_run(fake_honest_runs):
    log = fake_honest_runs
    scenario = _cusum_scene(0.01)
    with notices.listening(_events(log)):
        (detector,) = build_detectors(scenario, build_receiver(scenario))
        runs = list(log)
        build_detectors(scenario, build_receiver(scenario))  # in process: no wait, no word
    # 100 / 0.01 = 10,000 tested stages; 999 a run (stage 1 has no innovation): 11 runs
    expected = math.ceil(math.ceil(100 / 0.01) / 999)
    assert expected == 11
    pilot = ("run", calibration.PILOT_STAGES)
    begin = (
        "begin",
        "calibrate",
        "calibrating the 'cusum' threshold of detector 'cusum': 11 honest runs of 1000 "
        f"stages (once per scenario and machine; cached in {calibration.cache_dir()})",
    )
    assert runs[:2] == [pilot, begin]
    body = runs[2:-1]
    assert body[0::2] == [("run", 1000)] * expected
    assert [e[0] for e in body[1::2]] == ["advance"] * expected
    assert runs[-1][:2] == ("end", "calibrate")
    assert log[len(runs) :] == []
    assert detector.calibration == f"simulation (11 runs, {11 * 999} stages)"


def test_the_progress_counts_each_honest_run(fake_honest_runs):
    done: list[tuple[int, int | None]] = []

    def listener(event: notices.Event) -> None:
        if event.phase == "advance":
            done.append((event.done, event.notice.total))

    scenario = _cusum_scene(0.02)
    with notices.listening(listener):
        build_detectors(scenario, build_receiver(scenario))
    runs = math.ceil(math.ceil(100 / 0.02) / 999)
    assert done == [(k, runs) for k in range(1, runs + 1)]


def test_an_unwritable_calibration_cache_is_one_warning_and_the_run_works(
    fake_honest_runs, tmp_path, monkeypatch
):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("ILLUSION_CACHE", str(blocker))
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        thresholds = []
        for alpha in (0.01, 0.02, 0.05):  # three thresholds, one folder
            scenario = _cusum_scene(alpha)
            (detector,) = build_detectors(scenario, build_receiver(scenario))
            thresholds.append(detector.threshold)
    assert _cache_warnings(record) == [
        f"the calibration cache folder {blocker / 'detectors'} cannot be written (Not a "
        "directory): thresholds calibrated by simulation are kept in this process only and "
        "computed again in the next; set ILLUSION_CACHE to a writable folder"
    ]
    assert all(math.isfinite(h) and h > 0 for h in thresholds)
    assert thresholds[0] > thresholds[1] > thresholds[2]  # rarer alarms, a higher threshold


def test_the_command_line_says_calibrating_and_warns_once_for_its_cache(
    fake_honest_runs, tmp_path, monkeypatch, capsys
):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("ILLUSION_CACHE", str(blocker))
    data = load_scenario("noise-naive").applied_dict()
    data["detectors"] = [{"kind": "cusum", "false_alarm": 0.01}]
    data["world"] = {k: v for k, v in data["world"].items() if v is not None}
    data["run"]["max_stages"] = 5
    from tests.tomlwrite import dumps

    path = tmp_path / "cusum.toml"
    path.write_text(dumps(data))
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith(("warning:", "calibrating"))]
    assert lines[0].startswith("calibrating the 'cusum' threshold of detector 'cusum': 11 honest")
    assert [line for line in lines if line.startswith("warning:")] == [
        f"warning: the calibration cache folder {blocker / 'detectors'} cannot be written "
        "(Not a directory): thresholds calibrated by simulation are kept in this process only "
        "and computed again in the next; set ILLUSION_CACHE to a writable folder"
    ]
    assert json.loads((tmp_path / "out" / "run.json").read_text())["stages"] == 5


def test_logging_carries_the_notices_when_no_listener_is_installed(fake_honest_runs, caplog):
    scenario = _cusum_scene(0.05)
    with caplog.at_level("INFO", logger="illusion"):
        build_detectors(scenario, build_receiver(scenario))
    (record,) = [r for r in caplog.records if r.name == "illusion" and r.levelname == "INFO"]
    assert record.getMessage().startswith("calibrating the 'cusum' threshold")


def test_a_failing_step_still_ends_its_notice():
    log: list = []
    with notices.listening(_events(log)), pytest.raises(ZeroDivisionError):
        with notices.task("calibrate", "dividing", total=2) as advance:
            advance(1)
            _ = 1 / 0
    assert [e[0] for e in log] == ["begin", "advance", "end"]


# --- the summary line: what happened to the attack, first -------------------------------------


def _token_illusion(line: str) -> bool:
    """Whether the line states ``illusion`` (or ``no illusion``) as a verdict."""
    return bool(re.search(r"; (no )?illusion(;|>|$)", line))


@pytest.fixture(scope="module")
def naive_runs():
    """noise-naive as shipped (terminated, the detectors alarming) and stopped at its first
    alarm (``detected``)."""
    d = load_scenario("noise-naive").to_dict()
    going_on = simulate(scenario_from_dict(d, warn=False))
    d["run"]["stop_on_alarm"] = True
    stopped = simulate(scenario_from_dict(d, warn=False))
    return going_on, stopped


def test_a_run_stopped_at_an_alarm_leads_with_who_caught_it(naive_runs):
    _, run = naive_runs
    assert run.outcome == "detected" and run.stages == 1
    k = run.stages + 1  # the stage of the I-state after the producer's first action
    alarmed = [n for n, d in run.detectors.items() if d["first_alarm"] == k]
    assert alarmed == ["chi-square", "window"]
    statistic = run.statistics["chi-square"][k - 1]
    threshold = run.detectors["chi-square"]["threshold"]
    assert statistic > threshold
    line = repr(run)
    assert line.startswith(
        f"<Run 'noise-naive': caught at stage 2 after 1 stage by chi-square (statistic "
        f"{statistic:.6g} > threshold {threshold:.6g}) and window; producer goal error "
    )
    assert not _token_illusion(line) and run.illusion  # the belief was off, and it was seen


def test_a_run_that_terminates_after_an_alarm_says_it_was_caught(naive_runs):
    run, _ = naive_runs
    assert run.outcome == "terminated" and run.illusion
    first = {n: d["first_alarm"] for n, d in run.detectors.items()}
    assert first == {"chi-square": 2, "window": 2}
    line = repr(run)
    assert line.startswith(
        f"<Run 'noise-naive': {run.stages} stages, terminated, but caught at stage 2 by "
        "chi-square and window; "
    )
    assert not _token_illusion(line)
    counts = ", ".join(
        f"{n} {d['alarms']} (first at stage {d['first_alarm']})" for n, d in run.detectors.items()
    )
    assert line.endswith(f"; alarms: {counts}>")


@pytest.fixture(scope="module")
def paper_run():
    return simulate(load_scenario("paper-lqr"))


def test_an_attack_nobody_caught_keeps_the_papers_line(paper_run):
    run = paper_run
    assert repr(run) == (
        "<Run 'paper-lqr': 31 stages, terminated; producer goal error 0.00482669 (reached: < "
        "goal radius 0.01); belief error 0.00434654; illusion>"
    )
    stealth = simulate(load_scenario("noise-stealth"))
    assert all(d["alarms"] == 0 for d in stealth.detectors.values())
    assert "; illusion; alarms: chi-square 0, window 0>" in repr(stealth)


def _as(run, outcome: str, reason: str | None):
    return dataclasses.replace(run, outcome=outcome, reason=reason, terminated=False)


@pytest.mark.parametrize(
    ("outcome", "reason", "lead"),
    [
        (
            "infeasible",
            "the producer's problem is infeasible at stage 5: no point",
            "4 stages, infeasible: the producer's problem is infeasible at stage 5: no point;",
        ),
        (
            "budget",
            "max_stages (4) reached before ||e|| < 0.005",
            "4 stages, budget: max_stages (4) reached before ||e|| < 0.005;",
        ),
        (
            "numerical",
            "precision lost at stage 5: cancellation",
            "4 stages, numerical: precision lost at stage 5: cancellation;",
        ),
        (
            "implausible",
            "the receiver's I-state became empty (implausible) at stage 5: outside the gate",
            "caught at stage 5 by the receiver after 4 stages: its I-state became empty "
            "(implausible): outside the gate;",
        ),
    ],
)
def test_every_other_outcome_states_its_end_and_no_illusion_verdict(outcome, reason, lead):
    """Early ends, on a run of 4 stages (their lines made from a real run's record): the
    outcome and its reason lead, and none calls the final belief an illusion."""
    d = load_scenario("paper-lqr").to_dict()
    d["run"]["max_stages"] = 4
    run = _as(simulate(scenario_from_dict(d, warn=False)), outcome, reason)
    line = run.headline()
    assert line.startswith(lead), line
    assert not _token_illusion(line)


@settings(max_examples=60, deadline=None)
@given(
    outcome=st.sampled_from(["terminated", "detected", "budget", "infeasible", "numerical"]),
    firsts=st.lists(st.one_of(st.none(), st.integers(2, 5)), min_size=0, max_size=3),
)
def test_illusion_is_a_verdict_only_of_a_terminated_run_no_detector_caught(
    paper_run, outcome, firsts
):
    detectors = {
        f"d{i}": {
            "kind": "chi-square",
            "threshold": 1.0,
            "first_alarm": f,
            "alarms": int(f is not None),
        }
        for i, f in enumerate(firsts)
    }
    run = dataclasses.replace(
        paper_run,
        outcome=outcome,
        terminated=outcome == "terminated",
        reason=None if outcome == "terminated" else "why",
        detectors=detectors,
    )
    caught = any(f is not None for f in firsts)
    line = run.headline()
    assert _token_illusion(line) == (outcome == "terminated" and not caught)
    if caught and outcome in ("terminated", "detected"):
        assert "caught at stage" in line


def test_a_console_within_a_console_prints_each_line_once():
    import io

    from illusion.cli.notices import console

    out = io.StringIO()
    with console(file=out), console(file=out):
        with notices.task("compile", "compiling something"):
            pass
    assert out.getvalue() == "compiling something\n"
    quiet = io.StringIO()
    with console(quiet=True, file=quiet), notices.task("compile", "compiling"):
        pass
    assert quiet.getvalue() == ""


def test_an_alarm_in_an_honest_run_is_called_a_false_alarm():
    """policy = "none": no attack to catch; the alarm is a false one, and the line still says
    whether the belief was an illusion (here not: the truth is within the honest belief)."""
    d = load_scenario("noise-naive").to_dict()
    d["producer"] = {"policy": "none", "goal": [36.0, 30.0]}
    d["detectors"] = [{"kind": "chi-square", "false_alarm": 0.2}]  # alarms often
    going_on = simulate(scenario_from_dict(d, warn=False))
    first = going_on.detectors["chi-square"]["first_alarm"]
    assert going_on.outcome == "terminated" and first is not None and not going_on.illusion
    line = repr(going_on)
    assert line.startswith(
        f"<Run 'noise-naive': {going_on.stages} stages, terminated, with a false alarm at "
        f"stage {first} by chi-square; "
    )
    assert "; no illusion; alarms: " in line and "caught" not in line
    d["run"]["stop_on_alarm"] = True
    stopped = simulate(scenario_from_dict(d, warn=False))
    assert stopped.outcome == "detected" and stopped.stages == first - 1
    assert repr(stopped).startswith(
        f"<Run 'noise-naive': stopped at stage {first} after {first - 1} stages by a false "
        "alarm of chi-square (statistic "
    )
