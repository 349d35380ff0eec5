"""docs/tutorial.md, run as written: its files, commands and the numbers it quotes."""

from __future__ import annotations

import json
import os

import pytest

from illusion.cli import main

from .conftest import ROOT

TUTORIAL = (ROOT / "docs" / "tutorial.md").read_text(encoding="utf-8")


def blocks(lang: str) -> list[str]:
    """The fenced code blocks of the tutorial whose info string is ``lang``."""
    found, current, info = [], None, None
    for line in TUTORIAL.splitlines(keepends=True):
        if line.startswith("```"):
            if current is None:
                current, info = [], line[3:].strip()
            else:
                if info == lang:
                    found.append("".join(current))
                current = None
        elif current is not None:
            current.append(line)
    return found


@pytest.fixture
def workdir(tmp_path):
    old = os.getcwd()
    os.chdir(tmp_path)
    towers, sweep = blocks("toml")
    (tmp_path / "my-towers.toml").write_text(towers)
    (tmp_path / "my-sweep.toml").write_text(sweep)
    yield tmp_path
    os.chdir(old)


def commands() -> list[list[str]]:
    lines = [line for block in blocks("") for line in block.splitlines()]
    return [line.split()[1:] for line in lines if line.startswith("illusion ")]


def test_the_tutorial_runs_as_written(workdir, capsys):
    cmds = {c[0] + (" " + c[1] if c[0] != "sweep" else ""): c for c in commands()}
    assert main(cmds["check my-towers.toml"]) == 0
    assert "my-towers.toml: ok (advanced receiver, mpc producer)" in capsys.readouterr().out

    assert main(cmds["run my-towers.toml"]) == 0
    out = capsys.readouterr().out
    assert "<Run 'my-towers': 75 stages, terminated; producer goal error 0.00447" in out
    wrote = "wrote out/my-towers/: trajectory.csv, trajectory.png, run.json"
    assert out.splitlines()[-1] == wrote and f"`{wrote}`" in TUTORIAL
    doc = json.loads((workdir / "out/my-towers/run.json").read_text())
    assert doc["all_plausible"] and doc["illusion"]
    assert max(doc["max_abs_action"]) <= 2.0 + 1e-7

    assert main(cmds["plot out/my-towers/run.json"]) == 0
    assert (workdir / "out/my-towers/scene.pdf").exists()
    assert main(cmds["report out/my-towers/run.json"]) == 0
    assert (workdir / "out/my-towers/report.html").exists()

    # Step 4: the LQR variant, made as the text says.
    text = (workdir / "my-towers.toml").read_text().replace('policy = "mpc"', 'policy = "lqr"')
    (workdir / "my-towers-lqr.toml").write_text(text)
    assert main(cmds["run my-towers-lqr.toml"]) == 0
    lqr = json.loads((workdir / "out/my-towers-lqr/run.json").read_text())
    assert lqr["terminated"] is False and lqr["all_plausible"] is False
    assert "outside the gate [8, 12] x [18, 22]" in lqr["reason"]

    # The typo of step 2 gets the line the tutorial shows.
    (workdir / "typo.toml").write_text(text.replace("gain =", "gian ="))
    capsys.readouterr()
    assert main(["check", "typo.toml"]) == 2
    expected = "receiver.gian: unknown key 'gian'; did you mean 'gain'?"
    assert capsys.readouterr().err == f"error: typo.toml: {expected}\n"
    assert f"error: my-towers.toml: {expected}" in TUTORIAL

    # Step 5: the Python snippet.
    python, _ = blocks("python")
    exec(compile(python, "tutorial", "exec"), {})
    assert (workdir / "scene.pdf").exists()


def test_the_tutorial_noise_section(workdir, capsys):
    """Step 7: the noisy LQR run prints the line the tutorial shows; its claims hold."""
    cmds = {c[0] + " " + c[1]: c for c in commands()}
    assert {"roc noise-naive", "roc noise-stealth", "run noise-stealth"} <= set(cmds)
    assert main([*cmds["run noise-lqr-vs-kalman"], "--quiet"]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert line.startswith("<Run 'noise-lqr-vs-kalman'") and f"\n{line}\n" in TUTORIAL
    doc = json.loads((workdir / "out/noise-lqr/run.json").read_text())
    stat = doc["trajectory"]["detector"]["chi-square"][1]
    assert round(stat) == 271 and "is 271 against a threshold of 16.3" in TUTORIAL
    # Paper's receiver under noise: implausible at stage 1, with the reason quoted.
    from illusion import load_scenario, simulate
    from illusion.config.scenario import scenario_from_dict

    data = load_scenario("paper-lqr").to_dict()
    data["world"]["noise"] = {"kind": "log-normal", "sigma_db": 1.0}
    run = simulate(scenario_from_dict(data, warn=False))
    assert run.outcome == "implausible" and "at stage 1" in run.reason
    assert "the circles of the trilateration do not meet at one point" in run.reason
    (_, noisy) = blocks("python")
    exec(compile(noisy, "tutorial", "exec"), {})


def test_the_tutorial_sweep(workdir):
    (sweep,) = [c for c in commands() if c[0] == "sweep"]
    argv = [*sweep[: sweep.index("--workers")], "--workers", "1", "--quiet"]
    assert main(argv) == 0
    rows = (workdir / "out/my-sweep/results.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 20


def test_the_tutorial_producers_section(workdir, capsys):
    """Step 8: the limited and the non-omniscient producers print the lines shown, and the
    claims made of them hold."""
    cmds = {c[0] + " " + c[1]: c for c in commands()}
    for name, out in (("limits-mpc", "out/limits-mpc"), ("noise-sight", "out/noise-sight")):
        assert main([*cmds[f"run {name}"], "--quiet"]) == 0
        line = capsys.readouterr().out.splitlines()[0]
        assert line.startswith(f"<Run '{name}'") and f"\n{line}\n" in TUTORIAL
        doc = json.loads((workdir / out / "run.json").read_text())
        assert doc["all_plausible"] and doc["illusion"]
    doc = json.loads((workdir / "out/limits-mpc/run.json").read_text())
    assert doc["limits_respected"] is True and doc["stages"] == 112
    from illusion import load_scenario, simulate

    tight = load_scenario("limits-mpc").with_changes(
        {"producer.limits": {"min": 0.8, "max": 1.2}}, warn=False
    )
    run = simulate(tight)
    assert run.outcome == "infeasible" and run.stages == 0 and "tower" in run.reason
