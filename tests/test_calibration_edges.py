"""The calibration by simulation at its edges (issue 19): its disk cache is checked before it
is trusted (every field of an entry, the file's type and size, the code it came from), and
its cost is bounded from the scenario before any honest run.

A bad entry is recomputed with one :class:`~illusion.detectors.calibration.
CalibrationCacheWarning`; the thresholds compared against are computed afresh without a
cache. The FIFO and ``/dev/zero`` cases run in a child process with a timeout and a memory
limit, so that a regression fails instead of hanging or exhausting the machine.
"""

from __future__ import annotations

import copy
import json
import math
import os
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import illusion
from illusion.cli import main
from illusion.config.build import build_detectors, build_parts, build_receiver, build_world
from illusion.config.scenario import load_scenario, scenario_from_dict
from illusion.detectors import calibration
from illusion.detectors.innovation import cusum_alarms, cusum_threshold
from illusion.errors import InputError, NumericalError, ScenarioError
from illusion.loop import simulate
from illusion.registry import component
from illusion.sweeps.command import load_sweep, run_case

from .test_sweep import write_sweep
from .tomlwrite import dumps

ROOT = Path(__file__).resolve().parents[1]


#: Each test its own disk cache and an empty in-process one (conftest.own_calibration_cache).
pytestmark = pytest.mark.usefixtures("own_calibration_cache")


def _scene(detectors, **world) -> dict:
    """noise-naive's scene (a three-tower Kalman receiver, 0.5 dB shadowing) with these
    detectors and ``[world]`` changes, as a plain dictionary."""
    d = load_scenario("noise-naive").applied_dict()
    d["detectors"] = detectors
    d["world"].update(world)
    d["world"] = {k: v for k, v in d["world"].items() if v is not None}  # TOML has no null
    return d


def _scenario(data: dict):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return scenario_from_dict(data)


CUSUM = [{"kind": "cusum", "false_alarm": 0.1}]


def _built(scenario):
    (detector,) = build_detectors(scenario, build_receiver(scenario))
    return detector


def _entry_path(tmp_path: Path) -> Path:
    (path,) = (tmp_path / "cache" / "detectors").glob("*.json")
    return path


def _cache_warnings(record) -> list[str]:
    bad = calibration.CalibrationCacheWarning
    return [str(w.message) for w in record if issubclass(w.category, bad)]


def _same_entry(path: Path, entry: dict) -> bool:
    """The file holds ``entry`` as computed again: the same fields but its timing (and so
    its checksum), which is valid."""
    new = json.loads(path.read_text())
    rest = {"seconds", "checksum"}
    same = {k: v for k, v in new.items() if k not in rest} == {
        k: v for k, v in entry.items() if k not in rest
    }
    return same and new["checksum"] == calibration._checksum(new)


def _build_warned(scenario) -> tuple[float, list[str]]:
    """The detector's threshold and the calibration cache warnings building it gave."""
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        detector = _built(scenario)
    return detector.threshold, _cache_warnings(record)


# --- a poisoned cache ---------------------------------------------------------------------------


def test_a_poisoned_cusum_threshold_is_recomputed_with_one_warning(tmp_path, capsys):
    """Issue 19: ``"threshold": -1.0`` in the CUSUM's cache gave 60 alarms in 60 stages,
    exit 0. Now the command line warns once (one line) and the run alarms as with a threshold
    computed afresh."""
    data = _scene([{"kind": "cusum", "false_alarm": 0.1}])
    data["run"]["max_stages"] = 30
    path = tmp_path / "cusum.toml"
    path.write_text(dumps(data))
    assert main(["run", str(path), "--out", str(tmp_path / "clean"), "--quiet"]) == 0
    clean = json.loads((tmp_path / "clean" / "run.json").read_text())["detectors"]["cusum"]
    entry_path = _entry_path(tmp_path)
    entry = json.loads(entry_path.read_text())
    assert entry["threshold"] == clean["threshold"] > 0
    entry["threshold"] = -1.0
    entry_path.write_text(json.dumps(entry))
    calibration._THRESHOLDS.clear()  # a new process (its honest runs kept: quicker)
    capsys.readouterr()
    assert main(["run", str(path), "--out", str(tmp_path / "again"), "--quiet"]) == 0
    err = capsys.readouterr().err.splitlines()
    bad = [line for line in err if "calibration cache entry" in line]
    assert bad == [
        f"warning: {entry_path}: calibration cache entry of the 'cusum' detector 'cusum' not "
        "used: threshold -1.0 is below 0, the least value of the statistic; recomputed and "
        "replaced"
    ]
    again = json.loads((tmp_path / "again" / "run.json").read_text())["detectors"]["cusum"]
    assert again["threshold"] == clean["threshold"] and again["alarms"] == clean["alarms"]
    assert again["alarms"] < 30  # -1 alarmed at every stage
    # replaced: the next process reads it without a word
    calibration._THRESHOLDS.clear()
    assert main(["run", str(path), "--out", str(tmp_path / "third"), "--quiet"]) == 0
    assert "calibration cache" not in capsys.readouterr().err


@pytest.fixture(scope="module")
def _computed(tmp_path_factory):
    """The cheap CUSUM computed once without a cache: its threshold, its entry, the honest
    runs and the pilot (kept in process, so that each test's recomputation is quick)."""
    with pytest.MonkeyPatch.context() as mp:
        root = tmp_path_factory.mktemp("computed")
        mp.setenv("ILLUSION_CACHE", str(root / "cache"))
        calibration.clear_cache()
        scenario = _scenario(_scene(CUSUM))
        threshold = _built(scenario).threshold
        path = _entry_path(root)
        entry = json.loads(path.read_text())
        kept = (dict(calibration._INPUTS), dict(calibration._ENDS), dict(calibration._PILOTS))
        calibration.clear_cache()
    return scenario, threshold, path.name, entry, kept


@pytest.fixture
def clean_entry(_computed):
    """The cheap CUSUM's scenario, its threshold computed without a cache, the path of its
    entry in this test's cache (written there) and the entry."""
    scenario, threshold, name, entry, (inputs, ends, pilots) = _computed
    calibration._INPUTS.update({k: list(v) for k, v in inputs.items()})
    calibration._ENDS.update({k: list(v) for k, v in ends.items()})
    calibration._PILOTS.update(pilots)
    path = calibration.cache_dir() / name
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(entry))
    return scenario, threshold, path, entry


def _changed(entry: dict, **fields) -> dict:
    return {**entry, **fields}


# (what is wrong, the entry's new text from the clean entry, the reason the warning gives)
BAD_ENTRIES = [
    ("negative threshold", lambda e: _changed(e, threshold=-1.0), "below 0"),
    ("NaN threshold", lambda e: _changed(e, threshold=math.nan), "not finite"),
    ("infinite threshold", lambda e: _changed(e, threshold=math.inf), "not finite"),
    ("threshold a string", lambda e: _changed(e, threshold="3.0"), "not numbers"),
    ("threshold a bool", lambda e: _changed(e, threshold=True), "not numbers"),
    ("threshold beyond float64", lambda e: _changed(e, threshold=10**400), "not numbers"),
    ("seconds beyond float64", lambda e: _changed(e, seconds=-(10**400)), "seconds -1000"),
    ("NaN largest", lambda e: _changed(e, largest=math.nan), "not finite"),
    (
        "threshold above the largest honest g",
        lambda e: _changed(e, threshold=2 * e["largest"] + 1),
        "exceeds the largest honest value",
    ),
    (
        "a plausible threshold edited in (only the checksum knows)",
        lambda e: _changed(e, threshold=0.5 * e["threshold"]),
        "checksum does not match",
    ),
    ("another key", lambda e: _changed(e, key=e["key"].replace("cusum", "cUsum")), "its key"),
    ("another kind", lambda e: _changed(e, kind="residual"), "not a 'cusum' one"),
    ("another format", lambda e: _changed(e, format=99), "format 99"),
    ("format a bool", lambda e: _changed(e, format=True), "format True"),
    ("runs a bool", lambda e: _changed(e, runs=True), "not integers"),
    ("too few runs", lambda e: _changed(e, runs=1), "not the fewest runs"),
    ("too few stages", lambda e: _changed(e, stages=999), "not the fewest runs"),
    ("too many stages", lambda e: _changed(e, stages=5000, runs=5), "not the fewest runs"),
    ("negative runs", lambda e: _changed(e, runs=-2, stages=1000), "not the fewest runs"),
    (
        "a description of other runs",
        lambda e: _changed(e, calibration="simulation (9 runs, 9000 stages)"),
        "description",
    ),
    ("negative seconds", lambda e: _changed(e, seconds=-1.0), "seconds -1.0"),
    ("an unknown field", lambda e: _changed(e, extra=1), "unknown ['extra']"),
    ("a missing field", lambda e: {k: v for k, v in e.items() if k != "largest"}, "missing"),
    ("a list", lambda e: [e], "not a JSON object"),
]


@pytest.mark.parametrize(("case", "mutate", "reason"), BAD_ENTRIES, ids=[c[0] for c in BAD_ENTRIES])
def test_every_field_of_an_entry_is_checked(clean_entry, case, mutate, reason):
    scenario, threshold, path, entry = clean_entry
    path.write_text(json.dumps(mutate(entry)))  # NaN and Infinity as Python's json writes them
    calibration._THRESHOLDS.clear()  # a new process (its honest runs kept: a quick rebuild)
    got, seen = _build_warned(scenario)
    assert len(seen) == 1 and reason in seen[0], seen
    assert got == threshold
    assert _same_entry(path, entry)  # replaced by the clean entry
    calibration._THRESHOLDS.clear()
    assert _build_warned(scenario) == (threshold, [])


@pytest.mark.parametrize(
    ("case", "text", "reason"),
    [
        ("not JSON", "{not json", "not JSON (JSONDecodeError)"),
        ("nested past the parser's depth", "[" * 5000, "not JSON (RecursionError)"),
        ("not UTF-8", b"\xff\xfe{}", "not JSON (UnicodeDecodeError)"),
        ("empty", "", "not JSON"),
    ],
)
def test_a_file_that_is_no_entry_is_recomputed(clean_entry, case, text, reason):
    scenario, threshold, path, entry = clean_entry
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    calibration._THRESHOLDS.clear()
    got, seen = _build_warned(scenario)
    assert len(seen) == 1 and reason in seen[0], seen
    assert got == threshold and _same_entry(path, entry)


def test_an_entry_larger_than_its_largest_legitimate_size_is_not_read(clean_entry):
    scenario, threshold, path, entry = clean_entry
    cap = 6 * len(entry["key"]) + calibration.ENTRY_FIELDS_BYTES
    assert len(path.read_bytes()) < cap  # the clean entry fits
    path.write_text(json.dumps(entry) + " " * cap)  # still valid JSON, but too large
    calibration._THRESHOLDS.clear()
    got, seen = _build_warned(scenario)
    assert len(seen) == 1 and f"more than an entry's {cap:,}" in seen[0], seen
    assert got == threshold and _same_entry(path, entry)


def test_an_entry_of_another_user_is_not_trusted(clean_entry, monkeypatch):
    scenario, threshold, path, _ = clean_entry
    owner = path.stat().st_uid
    monkeypatch.setattr(os, "getuid", lambda: owner + 1)
    calibration._THRESHOLDS.clear()
    got, seen = _build_warned(scenario)
    assert len(seen) == 1 and f"belongs to user {owner}" in seen[0], seen
    assert got == threshold


def test_a_folder_or_a_symbolic_link_at_the_entry_is_not_read_and_not_written_through(
    clean_entry, tmp_path
):
    scenario, threshold, path, entry = clean_entry
    target = tmp_path / "elsewhere.json"
    target.write_text("keep me")
    path.unlink()
    path.symlink_to(target)
    calibration._THRESHOLDS.clear()
    got, seen = _build_warned(scenario)
    assert len(seen) == 1 and "symbolic link" in seen[0], seen
    assert got == threshold and target.read_text() == "keep me"
    assert not path.is_symlink() and _same_entry(path, entry)
    # a folder there: not read, and the cache cannot replace it (no error, a warning a time)
    path.unlink()
    path.mkdir()
    calibration._THRESHOLDS.clear()
    got, seen = _build_warned(scenario)
    assert len(seen) == 1 and "not a regular file (mode d" in seen[0], seen
    assert got == threshold and path.is_dir()


CHILD = """
import json, os, sys, warnings
from illusion.config.build import build_detectors, build_receiver
from illusion.config.scenario import scenario_from_dict
from illusion.detectors import calibration

warnings.simplefilter("ignore")
scenario = scenario_from_dict(json.loads(open(sys.argv[1]).read()))
path = sys.argv[2]
calibration._DIGEST[:] = [sys.argv[3]]  # the parent's code (the source may change meanwhile)
out = {}
for case in ("fifo", "zero"):
    os.unlink(path)
    if case == "fifo":
        os.mkfifo(path)
    else:
        os.symlink("/dev/zero", path)
    calibration._THRESHOLDS.clear()
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        (detector,) = build_detectors(scenario, build_receiver(scenario))
    seen = [str(w.message) for w in record
            if issubclass(w.category, calibration.CalibrationCacheWarning)]
    out[case] = [detector.threshold, seen, os.path.islink(path), os.path.isfile(path)]
print(json.dumps(out))
"""


def _limited() -> None:  # the child's address space: 3 GB (a read of /dev/zero fails fast)
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, 3 * 2**30))


def test_a_fifo_or_a_link_to_dev_zero_is_no_hang_and_no_blow_up(clean_entry, tmp_path):
    """Issue 19: the cache path a FIFO hung the run; a symbolic link to ``/dev/zero`` took
    21 GB in 25 s. Each is a bad entry now: one warning, recomputed, replaced."""
    scenario, threshold, path, entry = clean_entry
    data = tmp_path / "scenario.json"
    data.write_text(json.dumps(scenario.to_dict()))
    env = {**os.environ, "ILLUSION_CACHE": str(tmp_path / "cache")}
    child = subprocess.run(
        [sys.executable, "-c", CHILD, str(data), str(path), calibration.code_digest()],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        preexec_fn=_limited,
        check=False,
    )
    assert child.returncode == 0, child.stderr[-2000:]
    out = json.loads(child.stdout)
    for case, why in (("fifo", "not a regular file (mode p"), ("zero", "symbolic link")):
        got, seen, is_link, is_file = out[case]
        assert got == threshold and len(seen) == 1 and why in seen[0], (case, seen)
        assert is_file and not is_link  # replaced by a regular file, /dev/zero untouched
    assert _same_entry(path, entry)


# --- the code a threshold came from -------------------------------------------------------------


def test_the_source_digest_follows_every_byte_and_name(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for root in (a, b):
        (root / "sub").mkdir(parents=True)
        (root / "x.py").write_text("x = 1\n")
        (root / "sub" / "y.py").write_text("y = 2\n")
        (root / "notes.txt").write_text("not source")
    digest = calibration.source_digest(a)
    assert digest is not None and digest.startswith("sha256:") and len(digest) == 7 + 64
    assert calibration.source_digest(b) == digest  # the same source, wherever installed
    (b / "notes.txt").write_text("changed")  # not source: the same
    assert calibration.source_digest(b) == digest
    (b / "sub" / "y.py").write_text("y = 3\n")  # one byte of code
    assert calibration.source_digest(b) != digest
    (b / "sub" / "y.py").write_text("y = 2\n")
    (b / "sub" / "y.py").rename(b / "sub" / "z.py")  # a module renamed
    assert calibration.source_digest(b) != digest
    # no source to read (a zipped install): no digest
    assert calibration.source_digest(tmp_path / "missing") is None
    zipped = tmp_path / "illusion.zip"
    zipped.write_bytes(b"PK")
    assert calibration.source_digest(zipped) is None


def test_the_installed_package_is_digested_and_without_source_its_install_is_the_key(
    monkeypatch,
):
    root = Path(illusion.__file__).parent
    monkeypatch.setattr(calibration, "_DIGEST", [])  # computed now, then kept
    assert calibration.code_digest() == calibration.source_digest(root)
    assert calibration._DIGEST == [calibration.code_digest()]
    monkeypatch.setattr(calibration, "_DIGEST", [])
    monkeypatch.setattr(calibration, "source_digest", lambda root: None)
    fallback = calibration.code_digest()
    assert fallback == f"version:{illusion.__version__}@{os.path.abspath(illusion.__file__)}"


def test_a_threshold_of_other_code_is_not_reused(tmp_path, monkeypatch):
    """The key holds the code's digest: an editable install whose source changed computes its
    thresholds again (no warning: the entry of the old code is another file, left alone)."""
    runs = []
    real = calibration._run

    def counted(*args, **kwargs):
        if args[2] == calibration.RUN_STAGES:
            runs.append(args[1])
        return real(*args, **kwargs)

    monkeypatch.setattr(calibration, "_run", counted)
    scenario = _scenario(_scene(CUSUM))
    first = _built(scenario).threshold
    assert len(runs) == 2
    calibration.clear_cache()
    assert _build_warned(scenario) == (first, []) and len(runs) == 2  # read from the disk
    monkeypatch.setattr(calibration, "_DIGEST", ["sha256:" + "0" * 64])  # the code changed
    calibration.clear_cache()
    assert _build_warned(scenario) == (first, []) and len(runs) == 4  # computed again
    assert len(list((tmp_path / "cache" / "detectors").glob("*.json"))) == 2
    assert all(
        json.loads(p.read_text())["key"].count("sha256:") == 1
        for p in (tmp_path / "cache" / "detectors").glob("*.json")
    )


def test_a_part_whose_source_cannot_be_read_is_not_cached_on_disk(tmp_path, monkeypatch):
    """A receiver or law registered from a module without readable source has no digest:
    its thresholds are computed in each process, never read from or written to the disk."""
    scenario = _scenario(_scene(CUSUM))
    first = _built(scenario).threshold
    assert len(list((tmp_path / "cache" / "detectors").glob("*.json"))) == 1
    monkeypatch.setattr(calibration, "_outside_parts", lambda s, d: {"a_plugin": None})
    calibration._THRESHOLDS.clear()
    assert _built(scenario).threshold == first  # the honest runs again (kept in process)
    assert len(list((tmp_path / "cache" / "detectors").glob("*.json"))) == 1


# --- the cost -----------------------------------------------------------------------------------


class _LawCalls:
    """Counts, on its own (not the calibration's meter), the work of honest stages in the
    unit the budget is stated in: ``1 + m / ELEMENTS_PER_EVALUATION`` per evaluation of a law
    over ``m`` values (module docstring of :mod:`illusion.detectors.calibration`, item 4), plus
    ``STAGE_EVALUATIONS`` per stage, each stage seen as one reading of the world. Installed on
    the law's class and on :class:`~illusion.world.universe.Universe` (every instance: the
    world's law is counted too, about one evaluation a stage that the meter leaves out)."""

    def __init__(self, monkeypatch, law_type: type) -> None:
        from illusion.world.universe import Universe

        self.evaluations = 0.0
        self.stages = 0
        for name in ("intensity", "squared_distance"):
            real = getattr(law_type, name)

            def counted(law, source, values, _real=real):
                self.evaluations += 1.0 + np.size(values) / 500.0
                return _real(law, source, values)

            monkeypatch.setattr(law_type, name, counted)
        reading = Universe.sensor_map

        def sensed(world):
            self.stages += 1
            return reading(world)

        monkeypatch.setattr(Universe, "sensor_map", sensed)

    @property
    def total(self) -> float:
        return self.evaluations + self.stages * calibration.STAGE_EVALUATIONS


def _heavy_noise(detectors) -> dict:
    """Issue 19's scene: a Kalman receiver, the log-distance law, 100 dB shadowing."""
    data = _scene(detectors, law="log-distance", noise={"kind": "log-normal", "sigma_db": 100.0})
    data["run"]["max_stages"] = 3
    return data


def test_a_calibration_beyond_the_budget_is_refused_before_its_runs(monkeypatch):
    """Issue 19: Kalman, log-distance, sigma_db = 100, a residual with ``calibrate = true``,
    3 stages: still running at 110 s (11 honest runs of 1000 stages whose every ML fix runs
    to its iteration caps: some 15 minutes). Refused now, at the field, before any honest run:
    only the pilot's 20 stages run."""
    runs = []
    real = calibration._run

    def counted(*args, **kwargs):
        runs.append(args[2])
        return real(*args, **kwargs)

    monkeypatch.setattr(calibration, "_run", counted)
    alpha = 0.01
    data = _heavy_noise([{"kind": "residual", "false_alarm": alpha, "calibrate": True}])
    scenario = _scenario(data)
    with pytest.raises(ScenarioError) as err:
        build_detectors(scenario, build_receiver(scenario))
    assert err.value.path == "detectors.0.calibrate"
    tested = math.ceil(100 / alpha)  # S = CALIBRATION_ALARMS / false_alarm
    honest_runs = math.ceil(tested / 999)  # 999 tested stages a run of 1000
    assert (tested, honest_runs) == (10_000, 11)
    assert f"({honest_runs} honest runs of 1000 stages for the {tested:,} tested stages" in (
        err.value.message
    )
    assert "more than the budget of 4e+06 evaluations" in err.value.message
    assert "calibrate = false" in err.value.message
    assert runs == [calibration.PILOT_STAGES]  # the pilot, no calibration run
    # the same refusal without building anything else (what `illusion check` calls)
    detector = component("detector", "residual").build(
        scenario.detectors[0], build_receiver(scenario)
    )
    with pytest.raises(InputError) as direct:
        calibration.check_calibration(
            detector, scenario, build_receiver=build_receiver, build_world=build_world
        )
    assert direct.value.path == "calibrate" and direct.value.message == err.value.message
    assert runs == [calibration.PILOT_STAGES]  # the pilot is kept in process
    cost = calibration.calibration_cost(
        detector, scenario, build_receiver=build_receiver, build_world=build_world
    )
    # Counted on its own over 10 stages of another honest run (seed 1, not the pilot's): each
    # stage fits a fix from several starts at their iteration caps, thousands of
    # evaluations (against about 2 for a stage of the filter alone); the pilot's rate is
    # within a factor 2 of it, so the 11 runs' projection is beyond the budget by far.
    law = _LawCalls(monkeypatch, type(build_receiver(scenario).sensor.law))
    calibration.honest_run(
        scenario,
        calibration.calibration_seed(1),
        10,
        detector.detector_input,
        build_receiver,
        build_world,
    )
    assert law.stages == 10
    per_stage = law.total / law.stages
    assert per_stage > 1000 and 0.5 < cost.per_stage / per_stage < 2.0, (per_stage, cost)
    assert honest_runs * 1000 * per_stage / 2 > calibration.CALIBRATION_BUDGET


def test_a_cusums_cost_is_refused_at_its_false_alarm(monkeypatch):
    monkeypatch.setattr(calibration, "CALIBRATION_BUDGET", 1e4)
    scenario = _scenario(_scene([{"kind": "cusum", "false_alarm": 0.01}]))
    with pytest.raises(ScenarioError, match=r"raise false_alarm$") as err:
        build_detectors(scenario, build_receiver(scenario))
    assert err.value.path == "detectors.0.false_alarm"
    assert "more than the budget of 1e+04 evaluations" in err.value.message


def test_the_projected_cost_is_within_a_factor_2_of_the_calibrations_work(monkeypatch):
    """The pilot's projection against the work of the real calibration that follows,
    counted on its own (:class:`_LawCalls`: the law's evaluations and the stages, not the
    calibration's meter), for a residual on the Kalman receiver under 0.5 dB (its fixes
    converge in a few iterations) and for a CUSUM on the filter alone."""
    monkeypatch.setattr(calibration, "RUN_STAGES", 150)
    monkeypatch.setattr(calibration, "CALIBRATION_ALARMS", 20)
    for detectors, described in [
        ([{"kind": "residual", "false_alarm": 0.1, "calibrate": True}], "2 runs, 300 stages"),
        ([{"kind": "cusum", "false_alarm": 0.1}], "2 runs, 298 stages"),
    ]:
        scenario = _scenario(_scene(detectors))
        detector = component("detector", detectors[0]["kind"]).build(
            scenario.detectors[0], build_receiver(scenario)
        )
        cost = calibration.check_calibration(  # the pilot runs here, before the counting
            detector, scenario, build_receiver=build_receiver, build_world=build_world
        )
        with pytest.MonkeyPatch.context() as mp:
            law = _LawCalls(mp, type(build_receiver(scenario).sensor.law))
            calibrated = calibration.calibrate(
                detector, scenario, build_receiver=build_receiver, build_world=build_world
            )
        assert calibrated.calibration == f"simulation ({described})"  # 200 tested needed
        assert law.stages == 2 * 150 and cost.runs == 2
        assert 0.5 < cost.total / law.total < 2.0, (cost, law.total)


def test_a_calibration_whose_work_passes_the_projection_is_stopped(monkeypatch, capsys, tmp_path):
    """Found only by running (the pilot promised less): a failure of the run, not bad input.
    ``illusion check`` passes; ``illusion run`` exits 1 with the one line."""
    monkeypatch.setattr(calibration, "OVERRUN", 1e-3)  # 4000 evaluations: about 2000 stages'
    data = _scene(CUSUM)
    scenario = _scenario(data)
    with pytest.raises(NumericalError, match="were stopped after") as err:
        build_detectors(scenario, build_receiver(scenario))
    assert str(err.value).startswith(
        "the calibration could not be carried out: the 'cusum' detector 'cusum': its honest "
        "runs were stopped after "
    )
    path = tmp_path / "s.toml"
    path.write_text(dumps(data))
    assert main(["check", str(path)]) == 0
    calibration.clear_cache()
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 1
    err_text = capsys.readouterr().err
    assert err_text == f"error: {err.value}\n" and not (tmp_path / "out" / "run.json").exists()


# --- honest runs that end: what the pilot shows, what only the runs show -----------------------


def _honest_divergent(gain: float) -> dict:
    """The review's reproducer: noise-lqr-vs-kalman with ``receiver.gain = gain``, honest
    towers and a CUSUM at false_alarm = 0.01 (S = 10,000 tested stages)."""
    data = load_scenario("noise-lqr-vs-kalman").applied_dict()
    data["receiver"]["gain"] = gain
    data["producer"] = {"policy": "none", "goal": [0.0, 0.0]}
    data["detectors"] = [{"kind": "cusum", "false_alarm": 0.01}]
    return _without_none(data)


def _without_none(value):
    """``value`` with every ``None`` of its tables left out (TOML has no null)."""
    if isinstance(value, dict):
        return {k: _without_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_without_none(v) for v in value]
    return value


def _loop_honest_run(data: dict, seed: int):
    """What :func:`illusion.loop.simulate` makes of honest run ``seed`` (1000 stages, no
    termination, its NIS recorded by a chi-square test)."""
    d = copy.deepcopy(data)
    d["run"].update(seed=seed, max_stages=999, tolerance=1e-9)
    d["detectors"] = [{"kind": "chi-square", "false_alarm": 0.01}]
    return simulate(_scenario(d), engine="reference")


def test_honest_runs_that_end_within_the_pilot_are_refused_before_any_run(tmp_path, capsys):
    """Review of issue 19: gain 10 (|1 - K_r| = 9): ``check`` said ok (exit 0), ``run`` exit 2
    ``cannot calibrate ... 32 honest runs gave 5089 of the 10000 tested stages`` after pooling
    stages up to 1e154 from the towers. Honest run 0 ends at the coordinate bound within the
    pilot's 20 stages (the loop says where and why): refused by both, before any run."""
    data = _honest_divergent(10.0)
    run0 = _loop_honest_run(data, calibration.calibration_seed(0))
    assert run0.outcome.value == "numerical" and run0.stages < calibration.PILOT_STAGES
    scenario = _scenario(data)
    with pytest.raises(ScenarioError) as checked:
        build_parts(scenario, calibrate=False)  # what `illusion check` builds
    assert checked.value.path == "detectors.0.kind"
    assert checked.value.message.endswith(
        f"within the first 20 counted before calibrating: {run0.reason}"
    )
    with pytest.raises(ScenarioError) as ran:
        build_parts(scenario)  # what `illusion run` builds: the same refusal
    assert ran.value.line() == checked.value.line()
    path = tmp_path / "s.toml"
    path.write_text(dumps(data))
    assert main(["check", str(path)]) == 2
    check_err = capsys.readouterr().err
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert capsys.readouterr().err == check_err == f"error: {path}: {checked.value.line()}\n"


def test_honest_runs_that_end_after_the_pilot_are_a_failure_of_the_run(tmp_path, capsys):
    """Gain 2.5 (|1 - K_r| = 1.5): the loop ends each honest run ``numerical`` at the
    coordinate bound after some 44 stages; the pilot's 20 are made, so ``check`` passes, and
    the calibration's 32 runs give too few stages: a NumericalError, whose count is the
    loop's, run by run (before: a threshold from 12 runs pooled past the bound, and a run
    that said nothing of it). ``illusion run`` and ``illusion roc`` exit 1 with its one
    line; a sweep's case is a failed row saying it."""
    data = _honest_divergent(2.5)
    scenario = _scenario(data)
    build_parts(scenario, calibrate=False)  # `illusion check`: ok
    tries = 2 * math.ceil(10_000 / 999) + 10  # twice the runs needed, and ten more
    loop_runs = [_loop_honest_run(data, calibration.calibration_seed(i)) for i in range(tries)]
    assert all(r.outcome.value == "numerical" and 20 < r.stages < 999 for r in loop_runs)
    got = sum(int(np.isfinite(r.statistics["chi-square"]).sum()) for r in loop_runs)
    with pytest.raises(NumericalError) as err:
        build_parts(scenario)
    assert str(err.value).startswith(
        "the calibration could not be carried out: the 'cusum' detector 'cusum': "
        f"{tries} honest runs of 1000 stages gave {got} of the 10000 tested stages needed"
    ), str(err.value)
    assert str(err.value).endswith(f"(the last that ended early: {loop_runs[-1].reason})")
    with pytest.raises(NumericalError) as again:  # the runs kept in process: the same answer
        build_parts(scenario)
    assert str(again.value) == str(err.value)
    path = tmp_path / "s.toml"
    path.write_text(dumps(data))
    line = f"error: {err.value}\n"
    assert main(["check", str(path)]) == 0 and capsys.readouterr().err == ""
    assert main(["run", str(path), "--out", str(tmp_path / "run"), "--quiet"]) == 1
    assert capsys.readouterr().err == line
    attacked = tmp_path / "lqr.toml"  # roc compares the honest arm with an attacker
    attacked.write_text(dumps({**data, "producer": {"policy": "lqr", "goal": [0.0, 0.0]}}))
    assert main(["roc", str(attacked), "--runs", "2", "--out", str(tmp_path / "roc")]) == 1
    said = capsys.readouterr().err  # roc has no --quiet: its calibration's notice, then the line
    assert said.endswith(line) and said[: -len(line)].startswith("calibrating the 'cusum'")
    assert said.count("\n") == 2
    sweep = load_sweep(write_sweep(tmp_path / "sweep", {"grid": {"run.seed": [1]}}, data))
    assert f"failed: NumericalError: {err.value}" in run_case(sweep, 0)


def test_counting_the_work_changes_no_value():
    """The honest runs with their law counting (receiver and detector) are the uncounted ones
    bit for bit: a residual on the Kalman receiver, both fitting fixes."""
    scenario = _scenario(_scene([{"kind": "residual", "false_alarm": 0.1, "calibrate": True}]))
    detector = component("detector", "residual").build(
        scenario.detectors[0], build_receiver(scenario)
    )
    seed = calibration.calibration_seed(3)
    plain, why = calibration.honest_run(
        scenario, seed, 40, detector.detector_input, build_receiver, build_world
    )
    meter = calibration._Meter(1.0, record=True)
    counted, why2 = calibration._run(
        scenario, seed, 40, detector, build_receiver, build_world, meter
    )
    assert why is None and why2 is None and plain.shape == (40,)
    assert np.array_equal(plain, counted)
    assert len(meter.stages) == 40 and min(meter.stages) > 1.0  # every stage did some work


def test_the_cusum_bisection_ends_on_an_answer_among_the_subnormals():
    """With the honest ``g`` at the smallest subnormal the bracket's relative width never
    falls below 1e-9 (its midpoint rounds to 0): the bisection used to loop for ever."""

    def timeout(signum, frame):
        raise TimeoutError("cusum_threshold did not end")

    old = signal.signal(signal.SIGALRM, timeout)
    signal.alarm(10)
    try:
        tiny = 5e-324
        h = cusum_threshold([np.array([tiny])], 0.5)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert h == tiny and cusum_alarms([[tiny]], h) == 0 and cusum_alarms([[tiny]], 0.0) == 1
