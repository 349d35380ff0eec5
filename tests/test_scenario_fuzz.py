"""Fuzzing the scenario schema (issue 9): whatever is put in any field, validation gives a
valid :class:`Scenario` or one :class:`ScenarioError` whose line is one line naming a real
field path -- never another exception.

The field paths are the README's ("Scenario files"), written out here (not read from the
schema).
"""

from __future__ import annotations

import copy
import datetime
import json
import math
import re
import warnings

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from illusion.config.scenario import Scenario, scenario_from_dict
from illusion.errors import ScenarioError

from .conftest import PAPER_LQR

#: Every field of a scenario (README "Scenario files"), by section.
FIELDS = {
    "": ("name", "towers", "receiver", "producer", "run"),
    "towers": ("positions", "calibration"),
    "receiver": ("model", "gain", "goal", "start", "disturbance"),
    "producer": ("policy", "goal", "Q", "R", "horizon", "solver"),
    "run": ("tolerance", "max_stages", "goal_radius"),
}
FIELD_PATHS = {f"{s}.{k}" if s else k for s, keys in FIELDS.items() for k in keys}

#: A dotted path: bare keys or quoted ones, then array indices.
_PART = r'(?:[A-Za-z0-9_-]+|"(?:[^"\\]|\\.)*(?:\.\.\.)?")'
PATH_RE = re.compile(rf"^{_PART}(?:\.{_PART})?(?:\.\d+)*$")


def _bases() -> list[dict]:
    lqr = copy.deepcopy(PAPER_LQR)
    mpc = copy.deepcopy(PAPER_LQR)
    mpc["receiver"].update(model="motion-aware", disturbance=[[-1.0, 1.0], [-1.0, 1.0]])
    mpc["producer"].update(policy="mpc", horizon=10, solver="auto")
    full = copy.deepcopy(mpc)
    full["producer"]["Q"] = [[2, 0.5, 0, 0], [0.5, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    full["producer"]["R"] = [[1, 0], [0, 1]]
    full["run"]["goal_radius"] = 0.1
    return [lqr, mpc, full]


BASES = _bases()

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from([0, 1, -1, 2, 3, 4, 100, 1000, 1001, 10**5, 10**9, 2**63 - 1, 10**400]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-320, 1e-100, 1e-13, 0.3, 1e9, 1e10, 1e100, 1e308]),
    st.text(max_size=12),
    st.sampled_from(
        ["", "0.3", "10", "true", "mpc", "simple", "daqp", "a\nb", "\u2028", "x" * 500]
    ),
    st.datetimes(min_value=datetime.datetime(1, 1, 1), max_value=datetime.datetime(9999, 1, 1)),
    st.dates(),
)
values = st.recursive(
    scalars,
    lambda children: st.one_of(
        st.lists(children, max_size=6),
        st.lists(children, max_size=3).map(tuple),
        st.dictionaries(st.text(max_size=6), children, max_size=3),
    ),
    max_leaves=24,
)
#: Arrays shaped almost right: vectors, pairs of pairs, matrices, huge and empty lists.
shaped = st.one_of(
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=5),
    st.lists(st.lists(st.floats(-1e12, 1e12), min_size=0, max_size=5), min_size=0, max_size=6),
    st.integers(0, 6000).map(lambda n: [[float(i), float(i * i % 97)] for i in range(n)]),
    st.integers(0, 20000).map(lambda n: [1.0] * n),
    st.builds(list),
    st.builds(lambda: [[]]),
)
keys = st.one_of(
    st.sampled_from(sorted({k for ks in FIELDS.values() for k in ks})),
    st.text(max_size=8),
    st.sampled_from(["scenario", "grid", "random", "gian", "a\nb", "a.b", "\x00", ""]),
)


@st.composite
def mutated(draw) -> dict:
    data = copy.deepcopy(draw(st.sampled_from(BASES)))
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["set"] * 6 + ["element"] * 3 + ["delete", "top"]))
        section = draw(st.sampled_from(["towers", "receiver", "producer", "run"]))
        if not isinstance(data.get(section), dict):
            data[section] = {}
        if kind == "set":
            # Mostly a field of that section (its value is what is fuzzed), sometimes any key.
            key = draw(st.sampled_from(FIELDS[section])) if draw(st.integers(0, 9)) else draw(keys)
            data[section][key] = draw(st.one_of(values, shaped))
        elif kind == "element":
            vectors = [k for k, v in data[section].items() if isinstance(v, list) and v]
            if vectors:
                target = data[section][draw(st.sampled_from(vectors))]
                i = draw(st.integers(0, len(target) - 1))
                if isinstance(target[i], list) and target[i] and draw(st.booleans()):
                    target[i][draw(st.integers(0, len(target[i]) - 1))] = draw(values)
                else:
                    target[i] = draw(values)
        elif kind == "delete":
            if data[section]:
                data[section].pop(draw(st.sampled_from(sorted(data[section], key=str))))
            else:
                data.pop(section)
        else:
            key = draw(st.sampled_from(FIELDS[""])) if draw(st.integers(0, 3)) else draw(keys)
            data[key] = draw(values)
    return data


def _check_outcome(data) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            scenario = scenario_from_dict(data, file="fuzz.toml")
        except ScenarioError as exc:
            _check_error(exc)
            return
    assert isinstance(scenario, Scenario)
    # A valid scenario writes as strict JSON and validates again to itself.
    as_json = json.dumps(scenario.to_dict(), allow_nan=False)
    assert scenario_from_dict(json.loads(as_json), warn=False) == scenario


def _check_error(exc: ScenarioError) -> None:
    line = exc.line()
    assert line.splitlines() == [line], line
    assert line.isprintable(), line
    assert line.startswith("fuzz.toml: ")
    assert len(line) < 600, line
    if exc.path == "":
        assert exc.message in ("this is a sweep file (use `illusion sweep`)",) or (
            exc.message.startswith("a scenario must be a table")
        ), line
        return
    assert PATH_RE.match(exc.path), line
    parts = re.findall(_PART, exc.path)
    if exc.message.startswith("unknown key"):
        assert ".".join(parts[:-1]) in FIELDS, line  # the top level or a section
    elif exc.message.startswith("arrays or tables nested"):
        assert parts[0] in FIELDS[""], line
    else:
        head = ".".join(parts[:2]) if parts[0] in FIELDS and len(parts) > 1 else parts[0]
        assert head in FIELD_PATHS, line


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_fuzz_scenario_fields(data):
    _check_outcome(data)


@settings(max_examples=100, deadline=None)
@given(values)
def test_fuzz_whole_input(data):
    """Not even a table: still one ScenarioError."""
    _check_outcome(data)


def test_thousands_of_numeric_instances():
    """A seeded loop over 3000 random numeric scenarios (valid or not): never another error,
    and a valid one stays finite and within the documented magnitudes."""
    import numpy as np

    rng = np.random.default_rng(9)
    base = BASES[1]
    valid = 0
    for _ in range(3000):
        data = copy.deepcopy(base)
        scale = 10.0 ** rng.integers(-3, 11)
        data["towers"]["positions"] = (rng.normal(size=(rng.integers(2, 8), 2)) * scale).tolist()
        data["receiver"]["start"] = (rng.normal(size=2) * scale).tolist()
        data["receiver"]["gain"] = float(rng.normal() * 10.0 ** rng.integers(-2, 8))
        data["producer"]["horizon"] = int(rng.integers(0, 1200))
        data["run"]["max_stages"] = int(10.0 ** rng.uniform(0, 5.3))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                scenario = scenario_from_dict(data, file="fuzz.toml", warn=False)
        except ScenarioError as exc:
            _check_error(exc)
            continue
        valid += 1
        coords = np.array([*scenario.towers.positions, scenario.receiver.start])
        assert np.all(np.abs(coords) <= 1e9)
        assert (scenario.producer.horizon + 1) * scenario.run.max_stages <= 2_000_000
        assert math.isfinite(scenario.receiver.gain) and abs(scenario.receiver.gain) <= 1e6
    assert 100 < valid < 3000  # both outcomes were exercised
