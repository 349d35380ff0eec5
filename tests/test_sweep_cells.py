"""A detector's columns in a sweep's row (``sweeps.cases.detector_value``) for statistics that
are not finite: the loop tests no such statistic and ends the run ``numerical``, so the row
records the run (never a failed row from a JSON error) and counts only finite statistics."""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from illusion.sweeps.cases import detector_value


def _run(values: list[float], alarms: int) -> SimpleNamespace:
    return SimpleNamespace(
        detectors={"d": {"alarms": alarms, "first_alarm": None}},
        statistics={"d": np.array(values, dtype=float)},
    )


def test_an_infinite_statistic_is_written_null_and_not_tested():
    run = _run([math.nan, 1.5, math.inf, -math.inf], alarms=0)
    assert json.loads(detector_value(run, "d", "statistics")) == [None, 1.5, None, None]
    assert detector_value(run, "d", "alarm_rate") == 0.0  # 0 alarms in the 1 finite stage


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=30),
    st.integers(0, 30),
)
def test_the_cells_of_any_statistics_are_json_and_count_finite_stages(values, alarms):
    run = _run(values, alarms)
    written = json.loads(detector_value(run, "d", "statistics"))
    expected = [v if math.isfinite(v) else None for v in values]
    assert written == expected
    finite = sum(1 for v in values if math.isfinite(v))
    rate = detector_value(run, "d", "alarm_rate")
    assert rate == (alarms / finite if finite else None)
    assert detector_value(run, "d", "tested") == finite
    with pytest.raises(KeyError):
        detector_value(run, "d", "no-such-column")
