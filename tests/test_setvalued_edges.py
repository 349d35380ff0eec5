"""The set-valued receiver's cost, bounded by its inputs (issue 19: ``resolution = 1e-300``
took 4.1 GB within 41 s and was still at stage 1; ``1e-12``: 3 stages in 45 s, 842 MB).

A resolution whose polygons would need more segments than the receiver affords is refused at
build, at ``receiver.resolution``, with the numbers; what is accepted cuts at most
``MAX_PASS_VERTICES`` vertices a pass (counted here by a spy on the polygons it makes), and a
sector's polygon is capped as a full circle's is, still containing its annulus. Expected
numbers are this file's own arithmetic (the segment estimate written out).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import shapely

import illusion.receivers.setvalued as sv
from illusion.cli import main
from illusion.config.scenario import load_scenario, scenario_from_dict
from illusion.errors import InputError
from illusion.istate import Empty
from illusion.loop import simulate
from illusion.receivers.setvalued import SetValuedReceiver
from illusion.world.noise import BoundedRelative
from illusion.world.sensing import CalibratedSensor

from .tomlwrite import dumps

TOWERS = np.array([[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]])


def _scene(resolution: float, bound: float = 0.01, stages: int = 2) -> dict:
    d = load_scenario("paper-mpc-motion-aware").to_dict()
    d["world"]["noise"] = {"kind": "bounded", "bound": bound}
    d["receiver"]["model"] = "set-valued"
    d["receiver"]["resolution"] = resolution
    d["run"].update(max_stages=stages, tolerance=1e-6)
    return _no_none(d)


def _no_none(data):
    """Without its unset (``None``) fields, which TOML cannot hold."""
    if isinstance(data, dict):
        return {k: _no_none(v) for k, v in data.items() if v is not None}
    return data


def _width(towers: np.ndarray, b: float, exponent: float | None = None) -> float:
    """The widest annulus's relative width (d_hi - d_lo) / d, by hand: the paper's law reads
    r = 1 / (1 + d^2), so d_hi^2 = (1 + b)(1 + d^2) - 1 and d_lo^2 = (1 - b)(1 + d^2) - 1; a
    log-distance law (d0 = 1, beyond it) d_hi = d (1 + b)^(1/n), d_lo = d (1 - b)^(1/n). At
    0.1, 1 and 10 times the towers' extent from a tower."""
    extent = np.max(np.hypot(*(towers - towers.mean(axis=0)).T))
    d = extent * np.array([0.1, 1.0, 10.0])
    if exponent is None:
        hi = np.sqrt((1 + b) * (1 + d**2) - 1)
        lo = np.sqrt(np.maximum((1 - b) * (1 + d**2) - 1, 0.0))
    else:
        hi, lo = d * (1 + b) ** (1 / exponent), d * (1 - b) ** (1 / exponent)
    return float(min(2.0, np.max((hi - lo) / d)))


def _needed(resolution: float, width: float) -> float:
    """sqrt(x / (8 resolution)), x = min(2, 4 w): the segments per arc, by hand."""
    return math.sqrt(min(2.0, 4.0 * width) / (8.0 * resolution))


W = _width(TOWERS, 0.01)  # 0.0107: the paper's scene under b = 0.01
X = min(2.0, 4.0 * W)


@pytest.mark.parametrize("resolution", [1e-300, 1e-12, 1e-10])
def test_a_resolution_the_polygons_cannot_afford_is_refused_by_check_and_run(
    resolution, tmp_path, capsys
):
    path = tmp_path / "sv.toml"
    path.write_text(dumps(_scene(resolution)))
    need = _needed(resolution, W)
    if resolution == 1e-10:  # 7,307.3 segments per arc: 3 x 2 x 7,309 = 43,854 a pass
        assert 3 * 2 * (math.ceil(need) + 1) == 43_854 and need <= 8192
    for argv in (["check", str(path)], ["run", str(path), "--out", str(tmp_path / "o")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith(
            f"error: {path}: receiver.resolution: {resolution:g} would need about "
            f"sqrt(x / (8 resolution)) = {need:.3g} segments per arc of each annulus's polygon "
            f"(x = min(2, 4 w) = {X:.3g}, the set's width seen from its towers, w = {W:.3g} its "
            "annuli's relative width under the noise bound b = 0.01): "
        ), err
        # the finest allowed with three towers: 20,000 // 6 - 1 = 3,332 segments per arc
        assert err.rstrip().endswith(
            f"use at least {_round_up(X / (8 * 3332**2)):g} (the default is 0.00025)"
        )
    assert not (tmp_path / "o").exists()


def test_a_law_that_widens_the_annuli_asks_for_a_coarser_resolution():
    # Log-distance with n = 0.2: annuli ten times as wide as the paper's law's (2 b / n).
    from illusion.world.laws import LogDistanceLaw

    sensor = CalibratedSensor(
        TOWERS, np.ones(3), law=LogDistanceLaw(0.2), noise=BoundedRelative(bound=0.01)
    )
    finest = _round_up(X / (8 * 3332**2))
    SetValuedReceiver(_sensor(3, 0.01), 0.3, np.zeros(2), resolution=finest)  # the paper's
    with pytest.raises(InputError) as info:
        SetValuedReceiver(sensor, 0.3, np.zeros(2), resolution=finest)
    w = _width(TOWERS, 0.01, exponent=0.2)
    assert w == pytest.approx(0.1, rel=1e-3)
    assert f"w = {w:.3g} its annuli's relative width" in info.value.message
    assert info.value.message.endswith(
        f"use at least {_round_up(min(2, 4 * w) / (8 * 3332**2)):g} (the default is 0.00025)"
    )


def _round_up(v: float) -> float:
    e = math.floor(math.log10(v)) - 1
    return math.ceil(v / 10.0**e) * 10.0**e


def _sensor(n: int = 3, bound: float = 0.01, towers: np.ndarray | None = None):
    if towers is None:
        towers = TOWERS
    return CalibratedSensor(towers, np.ones(len(towers)), noise=BoundedRelative(bound=bound))


def _ring(n: int, rng: np.random.Generator) -> np.ndarray:
    angles = rng.uniform(0.0, 2.0 * math.pi, n)
    radii = rng.uniform(20.0, 60.0, n)
    return np.column_stack([20 + radii * np.cos(angles), 30 + radii * np.sin(angles)])


@pytest.mark.parametrize(
    ("n", "bound", "resolution"),
    [(3, 0.01, 4.5e-10), (3, 0.5, 1e-9), (2000, 0.01, 2.5e-4), (5000, 0.9, 0.1)],
)
def test_the_python_api_refuses_it_at_resolution_and_the_suggestion_is_accepted(
    n, bound, resolution
):
    towers = TOWERS if n == 3 else _ring(n, np.random.default_rng(1))
    sensor = _sensor(n, bound, towers)
    w = _width(towers, bound)
    with pytest.raises(InputError) as info:
        SetValuedReceiver(sensor, 0.3, np.zeros(2), resolution=resolution)
    assert info.value.path == "resolution"
    found = re.search(r"use at least ([0-9.e+-]+) \(", info.value.message)
    if found is not None:  # a resolution that fits: accepted, and within the budget
        finest = float(found.group(1))
        SetValuedReceiver(sensor, 0.3, np.zeros(2), resolution=finest)
        assert n * 2 * (math.ceil(_needed(finest, w)) + 1) <= 20_000
        assert n * 2 * (math.ceil(_needed(finest * 0.9, w)) + 1) > 20_000 or (
            _needed(finest * 0.9, w) > 8192
        )  # and it is the finest, to its two digits
    else:  # no resolution fits: fewer towers at the coarsest one
        most = int(re.search(r"at most ([0-9,]+) towers", info.value.message)[1].replace(",", ""))
        assert most == 20_000 // (2 * (math.ceil(_needed(0.1, w)) + 1))
        SetValuedReceiver(_sensor(most, bound, towers[:most]), 0.3, np.zeros(2), resolution=0.1)


def test_what_is_accepted_cuts_at_most_the_budget_a_pass(monkeypatch):
    # The finest resolution accepted for the paper's towers, two stages: each pass's annulus
    # polygons together within 20,000 vertices (counted), at most 5 passes a stage.
    made: list[int] = []
    real = sv.annulus_polygon

    def spy(*args, **kwargs):
        polygon, delta = real(*args, **kwargs)
        made.append(shapely.get_num_coordinates(polygon))
        return polygon, delta

    monkeypatch.setattr(sv, "annulus_polygon", spy)
    finest = _round_up(X / (8 * 3332**2))
    run = simulate(scenario_from_dict(_scene(finest), warn=False), engine="reference")
    assert run.outcome == "budget" and run.stages == 2
    per_polygon = 2 * (3332 + 1) + 2  # two arcs of 3,332 segments, each ring closed
    assert max(made) <= per_polygon
    assert sum(made) <= run.stages * 5 * 3 * per_polygon


def test_a_sector_is_capped_as_a_full_circle_and_still_contains_its_annulus():
    # A window far from the tower, a tolerance that asks for ~2.8e4 segments over it.
    centre, inner, outer = np.zeros(2), 99.0, 100.0
    window = (60.0, 60.0, 80.0, 80.0)  # inside the annulus's sector of about 0.28 rad
    tol = 1e-9 * outer
    polygon, delta = sv.annulus_polygon(centre, inner, outer, tol, window, max_segments=500)
    assert shapely.get_num_coordinates(polygon) <= 2 * (500 + 1) + 1
    # The excess is the capped step's: outer (sec(step / 2) - 1), step = span / 500.
    x0, y0, x1, y1 = window
    angles = [math.atan2(y, x) for x, y in ((x0, y1), (x1, y0))]
    step = (max(angles) - min(angles)) / 500
    assert delta == pytest.approx(outer * (1 / math.cos(step / 2) - 1), rel=1e-9)
    assert delta > tol  # the cap bites: the excess says by how much
    # Every point of the annulus within the window is in the polygon; none beyond delta.
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(x0, x1, 20_000), rng.uniform(y0, y1, 20_000)])
    r = np.hypot(pts[:, 0], pts[:, 1])
    inside = shapely.contains_xy(polygon, pts[:, 0], pts[:, 1])
    assert np.all(inside[(r >= inner) & (r <= outer)])
    assert not np.any(inside & ((r > outer + delta * (1 + 1e-9)) | (r < inner - 1e-9)))


def test_the_annulus_that_empties_the_set_is_found_by_bisection_as_by_a_scan():
    # 64 towers around the robot, honest readings except one that reads 30 % high.
    rng = np.random.default_rng(5)
    towers = _ring(64, rng)
    sensor = _sensor(64, 0.01, towers)
    rx = SetValuedReceiver(sensor, 0.3, np.zeros(2), resolution=1e-3)
    x = np.array([20.0, 30.0])
    y = 1.0 / (1.0 + ((towers - x) ** 2).sum(axis=1))
    y[40] *= 1.3
    out = rx.itf(None, None, y)
    assert isinstance(out, Empty)
    # The first prefix of annuli that meets in no area, by a plain scan (the specification).
    radii = sv.annulus_radii(sensor, y)
    inner, outer = np.sqrt(radii[0]), np.sqrt(radii[1])
    first = next(
        n
        for n in range(2, 65)
        if sv._meet(towers[:n], inner[:n], outer[:n], None, 1e-3, rx._segments)[0].is_empty
    )
    assert out.why.startswith(f"annulus {first} (tower {first},")
    assert first == 41  # the spoofed reading, tower 41 (1-based)
