"""The log-distance law's flat disc (issue 19 follow-up).

Under ``r_dB = s_dB - 10 n log10(max(d, d0) / d0)`` a reading of the source itself says only
"within ``d0``": that tower's preimage is the disc ``d <= d0``, not a circle. The preimage of
the readings is the set of points on every other tower's circle and inside every flat
tower's disc. Tested here:

* the calibration's counting law is the law it wraps (``flat`` included) but for its count;
"""

from __future__ import annotations

import dataclasses

import numpy as np

from illusion.detectors import calibration
from illusion.world.laws import LogDistanceLaw, SignalLaw


@dataclasses.dataclass(frozen=True)
class _EdgedLaw(LogDistanceLaw):
    """A law of another package: log-distance with a method :class:`SignalLaw` lacks."""

    name: str = "edged"

    def extra(self) -> float:
        return 7.0 * self.exponent


def test_the_counting_law_is_the_law_it_wraps_but_for_its_count():
    """Was: ``flat`` (added to SignalLaw after the wrapper) fell back to SignalLaw's "never
    flat" inside calibration runs, and a method a law adds was missing. Every public name of
    the law is the wrapped law's; only ``intensity`` and ``squared_distance`` count."""
    law = _EdgedLaw(3.0, 2.0)
    meter = calibration._Meter(1.0)
    counting = calibration._CountingLaw(law, meter)
    assert isinstance(counting, SignalLaw)
    names = {n for n in dir(law) if not n.startswith("_")} | {"_attenuation"}
    counted = {"intensity", "squared_distance"}
    for name in sorted(names - counted):
        got, want = getattr(counting, name), getattr(law, name)
        if callable(want):
            assert got.__self__ is law and got.__func__ is want.__func__, name
        else:
            assert got == want, name
    assert counting.extra() == 21.0
    source = np.array([1.0, 1.0, 1.0])
    r = np.array([1.0, 1.0 - 1e-13, 0.5])
    assert counting.flat(source, r).tolist() == [True, True, False]
    assert meter.total == 0.0
    d2 = np.array([0.5, 4.0, 9.0])
    np.testing.assert_array_equal(counting.intensity(source, d2), law.intensity(source, d2))
    np.testing.assert_array_equal(
        counting.squared_distance(source, r), law.squared_distance(source, r)
    )
    assert meter.total == 2 * (1.0 + 3 / calibration.ELEMENTS_PER_EVALUATION)
