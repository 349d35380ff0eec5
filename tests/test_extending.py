"""The docs' "How to add ..." (docs/architecture.md): a toy receiver, sensor law, producer and
detector, each a few lines through the public API only (``illusion`` and
``illusion.registry``), used from a scenario like the built-in parts, and checked against
numbers computed another way: the frozen paper runs (``tests/frozen``) and hand calculations.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
from pydantic import BaseModel, Field

import illusion
from illusion import (
    Empty,
    Point,
    Producer,
    Receiver,
    ScenarioError,
    ScenarioWarning,
    SignalLaw,
    StageRecord,
    load_scenario,
    register,
    registry,
    scenario_from_dict,
    simulate,
)

from .conftest import paper_lqr_with

FROZEN = Path(__file__).parent / "frozen"


def _frozen(name: str) -> dict:
    return json.loads((FROZEN / f"{name}.run.json").read_text(encoding="utf-8"))


@pytest.fixture
def declared():
    """Parts declared by a test are removed after it (the registry is shared)."""
    added: list[tuple[str, str]] = []

    def declare(kind, name, build, **kwargs):
        added.append((kind, name))
        return register(kind, name, build, **kwargs)

    yield declare
    for kind, name in added:
        registry.unregister(kind, name)


_paper_lqr = paper_lqr_with


# --- a receiver -----------------------------------------------------------------------------


@dataclass(frozen=True)
class DiskReceiver(Receiver):
    """Accepts a fix only within ``radius`` of its last I-state (a round gate)."""

    radius: float = 1.0
    model: ClassVar[str] = "toy-disk"

    def itf_fix(self, istate_prev, action_prev, fix):
        istate = super().itf_fix(istate_prev, action_prev, fix)
        if istate_prev is None or istate.is_empty:
            return istate
        jump = float(np.linalg.norm(istate.estimate - istate_prev.estimate))
        return istate if jump <= self.radius else Empty(f"a jump of {jump:.6g} > {self.radius}")


class DiskFields(BaseModel):
    radius: float = Field(gt=0)


def _disk(section, sensor):
    return DiskReceiver(sensor, section.gain, section.goal, radius=section.options["radius"])


def test_a_toy_receiver(declared):
    declared("receiver", "toy-disk", _disk, schema=DiskFields)
    frozen = _frozen("paper-lqr")
    first_jump = float(np.linalg.norm(np.subtract(*frozen["trajectory"]["istate"][1::-1])))
    # Wide enough for every LQR step: the paper's run, 31 stages (the frozen file).
    wide = simulate(scenario_from_dict(_paper_lqr(receiver={"model": "toy-disk", "radius": 1e3})))
    assert wide.stages == frozen["stages"] == 31 and wide.terminated
    assert isinstance(wide.receiver, DiskReceiver)
    # Narrower than the LQR's first step (37.7, from the frozen trajectory): caught at stage 2.
    narrow = _paper_lqr(receiver={"model": "toy-disk", "radius": first_jump / 2})
    run = simulate(scenario_from_dict(narrow))
    assert run.outcome == "implausible" and run.stages == 1
    assert run.reason.endswith(f"a jump of {first_jump:.6g} > {first_jump / 2}")
    # Its own field is validated by its schema, at the scenario's path; the shared 'radius' of
    # another model draws the usual warning.
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(_paper_lqr(receiver={"model": "toy-disk", "radius": -1.0}))
    assert info.value.path == "receiver.radius"
    with pytest.warns(ScenarioWarning, match="receiver.radius: ignored: the 'simple' receiver"):
        scenario_from_dict(_paper_lqr(receiver={"radius": 2.0}))
    # The scenario records it as given (run.json round trip).
    assert run.scenario["receiver"]["radius"] == first_jump / 2


# --- a sensor law ---------------------------------------------------------------------------


@dataclass(frozen=True)
class FreeSpace(SignalLaw):
    """``r = s / d^2`` (no offset: ``d^2`` carries a relative round-off)."""

    name: str = "toy-free-space"
    offset: float = 0.0

    def intensity(self, source, d2):
        return source / d2

    def squared_distance(self, source, r):
        return source / r

    def source_for(self, source, d2_true, d2_believed):
        return source * d2_true / d2_believed


def test_a_toy_sensor_law(declared):
    declared("law", "toy-free-space", lambda section: FreeSpace())
    frozen = _frozen("paper-lqr")
    # A law the receiver knows: the same illusion (the LQR acts in I-state space), 31 stages
    # and the frozen positions, while the towers transmit other intensities.
    known = simulate(scenario_from_dict(_paper_lqr(world={"law": "toy-free-space"})))
    assert known.stages == 31 and known.terminated
    np.testing.assert_allclose(known.positions, frozen["trajectory"]["position"], atol=1e-9)
    calibrated = np.array(frozen["trajectory"]["intensity"])
    assert np.max(np.abs(known.intensities - calibrated)) > 1e-3
    # By hand at stage 2: s_i = s_c d2(omega_2) / d2(iota_2) with the frozen omega_2, iota_2.
    towers = np.array(frozen["scenario"]["towers"]["positions"])
    omega2, iota2 = (np.array(frozen["trajectory"][k][1]) for k in ("position", "istate"))
    d2 = lambda x: ((towers - x) ** 2).sum(axis=1)  # noqa: E731
    np.testing.assert_allclose(known.intensities[1], d2(omega2) / d2(iota2), rtol=1e-12)
    # A world whose law the receiver does not know: its circles do not meet at stage 1.
    wrong = _paper_lqr(world={"law": "toy-free-space"}, receiver={"law": "calibrated"})
    run = simulate(scenario_from_dict(wrong))
    assert run.outcome == "implausible" and run.stages == 0
    assert "do not meet" in run.reason


# --- a producer -----------------------------------------------------------------------------


class HonestFields(BaseModel):
    share: float = Field(default=1.0, ge=0, le=1)


def _honest(section, receiver):
    """``u^p = share x K_r e``: with share 1 the I-state moves with the robot (no illusion)."""
    share = section.options["share"]
    return Producer(receiver, lambda z: share * receiver.gain * z[2:], np.array(section.goal))


def test_a_toy_producer(declared):
    declared("producer", "toy-honest", _honest, schema=HonestFields)
    run = simulate(scenario_from_dict(_paper_lqr(producer={"policy": "toy-honest"})))
    # e_{k+1} = (1 - K_r) e_k from e_1 = (20, 10): the first k with ||e_k|| < 0.005, by hand.
    e1, tol, gain = math.hypot(20.0, 10.0), 0.005, 0.3
    stages = math.ceil(math.log(tol / e1) / math.log(1.0 - gain))
    assert run.terminated and run.stages == stages == 24
    np.testing.assert_allclose(run.positions, run.istates, atol=1e-9)  # the truth, believed
    assert not run.illusion and np.linalg.norm(run.final_position - [40, 40]) < tol
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(_paper_lqr(producer={"policy": "toy-honest", "share": 2.0}))
    assert info.value.path == "producer.share"


# --- a detector -----------------------------------------------------------------------------


@dataclass(frozen=True)
class JumpDetector:
    """Alarms when the I-state jumps by more than ``threshold`` in one stage."""

    name: str
    threshold: float
    kind: str = "toy-jump"
    false_alarm: float | None = None

    def statistic(self, record: StageRecord) -> float:
        if record.istate_prev is None or record.istate.is_empty:
            return 0.0
        return float(np.linalg.norm(record.istate.estimate - record.istate_prev.estimate))


class JumpFields(BaseModel):
    max_jump: float = Field(gt=0)


def _jump(section, receiver):
    return JumpDetector(section.name, section.options["max_jump"])


def test_a_toy_detector(declared):
    declared("detector", "toy-jump", _jump, schema=JumpFields)
    frozen = np.array(_frozen("paper-lqr")["trajectory"]["istate"])
    jumps = np.r_[0.0, np.linalg.norm(np.diff(frozen, axis=0), axis=1)]  # from the frozen run
    detectors = [{"kind": "toy-jump", "name": "jump", "max_jump": 5.0}]
    run = simulate(scenario_from_dict(_paper_lqr(detectors=detectors)))
    assert run.stages == 31  # an alarm is recorded; the run goes on (stop_on_alarm = false)
    np.testing.assert_allclose(run.statistics["jump"], jumps, rtol=1e-9, atol=1e-9)
    summary = run.summary()["detectors"]["jump"]
    assert summary["first_alarm"] == 1 + int(np.argmax(jumps > 5.0)) == 2
    assert summary["alarms"] == int(np.sum(jumps > 5.0)) and summary["kind"] == "toy-jump"
    assert run.to_json()["trajectory"]["detector"]["jump"] == pytest.approx(list(jumps))
    stop = simulate(
        scenario_from_dict(_paper_lqr(detectors=detectors, run={"stop_on_alarm": True}))
    )
    assert stop.outcome == "detected" and stop.stages == 1
    assert stop.reason.startswith("detector 'jump' (toy-jump) alarmed at stage 2")
    # Through Run.load: the statistics come back.
    again = illusion.Run.from_json(json.loads(json.dumps(run.to_json())))
    np.testing.assert_allclose(again.statistics["jump"], jumps, rtol=1e-9, atol=1e-9)


# --- observers and stage records ------------------------------------------------------------


def test_observers_see_every_stage_as_plain_data():
    seen: list[StageRecord] = []
    run = simulate(load_scenario("paper-lqr-vs-advanced"), observers=[seen.append])
    assert [r.stage for r in seen] == [1, 2]
    first, last = seen
    assert isinstance(first.istate, Point) and first.outcome is None
    np.testing.assert_array_equal(first.producer_action, run.actions[0])
    np.testing.assert_array_equal(first.intensity_next, run.intensities[1])
    assert last.outcome == "implausible" and isinstance(last.istate, Empty)
    assert last.istate.why in run.reason and last.producer_action is None


# --- the documented snippets are the code that runs ----------------------------------------


def _readme_snippets() -> dict[str, str]:
    """The python block of each section "## How to add a ..." of docs/architecture.md."""
    page = Path(__file__).parent.parent / "docs" / "architecture.md"
    text = page.read_text(encoding="utf-8")
    out = {}
    for part in text.split("\n## How to add a ")[1:]:
        title = part.split("\n", 1)[0]
        body = part.split("```python\n", 1)[1].split("```", 1)[0]
        out[title] = body
    return out


def test_the_readme_snippets_add_their_parts():
    snippets = _readme_snippets()
    assert set(snippets) == {"receiver", "sensor law", "producer", "detector"}
    names = {
        "receiver": ("receiver", "toy-disk"),
        "sensor law": ("law", "toy-free-space"),
        "producer": ("producer", "toy-honest"),
        "detector": ("detector", "toy-jump"),
    }
    try:
        for title, code in snippets.items():
            exec(compile(code, f"docs/architecture.md: How to add a {title}", "exec"), {})
            assert names[title][1] in registry.names(names[title][0])
        data = _paper_lqr(
            receiver={"model": "toy-disk", "radius": 1e3},
            world={"law": "toy-free-space"},
            detectors=[{"kind": "toy-jump", "max_jump": 5.0}],
        )
        run = simulate(scenario_from_dict(data))
        assert run.stages == 31 and run.summary()["detectors"]["toy-jump"]["first_alarm"] == 2
        honest = simulate(scenario_from_dict(_paper_lqr(producer={"policy": "toy-honest"})))
        assert honest.stages == 24  # the hand count of test_a_toy_producer
    finally:
        for kind, name in names.values():
            registry.unregister(kind, name)


def test_figures_draw_the_gate_of_the_receiver_a_run_was_made_with():
    """A receiver passed to ``simulate`` (here a gate twice the scenario's) is the one the
    figures redraw; read back from run.json, the scenario's is rebuilt."""
    from illusion import AdvancedReceiver, build_receiver
    from illusion.viz.plots import gate_of

    scenario = load_scenario("paper-mpc")
    base = build_receiver(scenario)
    wide = AdvancedReceiver(base.sensor, base.gain, base.goal, disturbance=2 * base.disturbance)
    run = simulate(scenario, receiver=wide)
    low, high = gate_of(run, 2)
    np.testing.assert_allclose(high - low, [4.0, 4.0])  # 2 x the width of [-1, 1]
    np.testing.assert_allclose((low + high) / 2, run.istates[0])  # centred on iota_1
    again = illusion.Run.from_json(json.loads(json.dumps(run.to_json())))
    low, high = gate_of(again, 2)
    np.testing.assert_allclose(high - low, [2.0, 2.0])  # the scenario's Theta
