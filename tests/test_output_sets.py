"""Every command's outputs are one set (issue 19): ``reach`` and ``roc`` commit their files
through :class:`illusion.io.FileSet`, as ``run`` does (tests/test_cli_outputs.py): a newer set
replaces an older one as a whole, a full disk leaves the older set and names the file, a
kill or an exception part-way through the commit never leaves a marker beside files of
another run, and the next command removes what a killed one left."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from illusion.cli import main
from illusion.io import STAGING_PREFIX

from .conftest import SCENARIOS

REACH = "paper-mpc-motion-aware"


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


def _full_disk_for(monkeypatch, name: str) -> None:
    """Every atomic write of ``name`` goes to a disk that is full (``/dev/full``: ENOSPC when
    the file is flushed); the other files are written as usual."""
    real_fdopen = os.fdopen

    def fdopen(fd, mode="r", **kwargs):
        if f"/.{name}." in os.readlink(f"/proc/self/fd/{fd}"):
            os.close(fd)
            fd = os.open("/dev/full", os.O_WRONLY)
        return real_fdopen(fd, mode, **kwargs)

    monkeypatch.setattr(os, "fdopen", fdopen)


# ---------------------------------------------------------------------------------------------
# reach


@pytest.fixture(scope="module")
def reach_sets(tmp_path_factory) -> tuple[dict[str, bytes], dict[str, bytes]]:
    """The files of reach K = 5 and K = 15 (the same set gives the same bytes)."""
    sets = []
    for K in ("5", "15"):
        out = tmp_path_factory.mktemp("reach")
        assert main(["reach", REACH, "--stages", K, "--out", str(out)]) == 0
        sets.append(_files(out))
    return sets[0], sets[1]


def _folder(out: Path, files: dict[str, bytes]) -> Path:
    out.mkdir()
    for name, data in files.items():
        (out / name).write_bytes(data)
    return out


def test_a_reach_replaces_an_older_reach_as_a_whole(tmp_path, reach_sets, capsys):
    out = _folder(tmp_path / "reach", reach_sets[0])
    (out / "mine.txt").write_text("the user's own file")
    assert main(["reach", REACH, "--stages", "15", "--out", str(out)]) == 0
    assert _files(out) == {**reach_sets[1], "mine.txt": b"the user's own file"}
    assert sorted(p.name for p in out.iterdir()) == [
        "mine.txt",
        "reach.json",
        "reach.png",
        "reach.svg",
    ]
    assert json.loads((out / "reach.json").read_text())["stages"] == 15
    assert capsys.readouterr().out.splitlines()[-1] == (
        f"wrote {out}/: reach.png, reach.svg, reach.json"
    )


def test_a_full_disk_during_reach_names_the_file_and_keeps_the_older_set(
    tmp_path, capsys, monkeypatch
):
    """Before: ``error: No space left on device`` (no file named) and a truncated reach.svg
    beside the new reach.json."""
    out = tmp_path / "reach"
    assert main(["reach", REACH, "--stages", "5", "--out", str(out)]) == 0
    old = _files(out)
    _full_disk_for(monkeypatch, "reach.svg")  # the last figure
    capsys.readouterr()
    assert main(["reach", REACH, "--stages", "15", "--out", str(out)]) == 1
    assert capsys.readouterr().err == f"error: {out}/reach.svg: No space left on device\n"
    monkeypatch.undo()
    assert sorted(p.name for p in out.iterdir()) == sorted(old)  # no staging folder left
    assert _files(out) == old


def _kill_reach_at(tmp_path: Path, out: Path, when: str) -> int:
    """``illusion reach --stages 15`` in a process that kills itself (SIGKILL) right after
    its first file is renamed into ``out`` (``when = "first"``) or right after reach.json is
    (``"reach.json"``). Returns its exit status."""
    code = (
        "import os, signal, sys\n"
        "from illusion.cli import main\n"
        "real = os.replace\n"
        f"out, when = {str(out)!r}, {when!r}\n"
        "def replace(src, dst, **kw):\n"
        "    real(src, dst, **kw)\n"
        "    if os.path.dirname(os.path.abspath(dst)) == out and (\n"
        "        when == 'first' or os.path.basename(dst) == when\n"
        "    ):\n"
        "        os.kill(os.getpid(), signal.SIGKILL)\n"
        "os.replace = replace\n"
        f"sys.exit(main(['reach', {REACH!r}, '--stages', '15', '--out', out]))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True)
    return proc.returncode


@pytest.mark.parametrize("when", ["first", "reach.json"])
def test_a_killed_reach_never_leaves_its_marker_beside_older_figures(tmp_path, reach_sets, when):
    """Before: SIGKILL right after reach.json was replaced left the new reach.json (K = 15)
    beside the K = 5 figures. Now reach.json is renamed last: a kill before it leaves no
    marker (the set is being replaced), after it the whole new set."""
    old_files, new_files = reach_sets
    out = _folder(tmp_path / "reach", old_files)
    assert _kill_reach_at(tmp_path, out, when) == -signal.SIGKILL
    left = _files(out)
    if "reach.json" in left:
        assert left == new_files  # the marker only beside its own figures
    else:
        for name, data in left.items():  # figures of either run, no marker
            assert data in (old_files[name], new_files[name])
    assert when == "first" or left == new_files
    assert any(p.name.startswith(STAGING_PREFIX) for p in out.iterdir())  # the killed one's
    if when == "first":  # the next reach writes a complete set, removes what was left
        assert main(["reach", REACH, "--stages", "15", "--out", str(out)]) == 0
        assert sorted(p.name for p in out.iterdir()) == sorted(new_files)
        assert _files(out) == new_files


# ---------------------------------------------------------------------------------------------
# roc


@pytest.fixture(scope="module")
def gated(tmp_path_factory) -> Path:
    """paper-mpc with a gate detector, 20 stages: a study of 2 runs takes a fraction of a
    second in this process."""
    path = tmp_path_factory.mktemp("roc") / "gated.toml"
    text = (
        (SCENARIOS / "paper-mpc.toml").read_text().replace("max_stages = 1000", "max_stages = 20")
    )
    path.write_text(text + '\n[[detectors]]\nkind = "gate"\nname = "g"\n')
    return path


def _roc(gated: Path, out: Path) -> int:
    return main(["roc", str(gated), "--runs", "1", "--out", str(out), "--workers", "1", "--quiet"])


def _older_set(out: Path) -> dict[str, bytes]:
    """Mark the roc files of ``out`` as an older set's (other bytes, same names)."""
    (out / "roc.json").write_text('{"older": true}\n')
    (out / "roc.png").write_bytes(b"older png")
    (out / "roc.svg").write_bytes(b"older svg")
    return _files(out)


def test_a_full_disk_during_roc_names_the_file_and_keeps_the_older_set(
    gated, tmp_path, capsys, monkeypatch
):
    """Before: roc.json and roc.png were replaced, then roc.svg failed: a mix of two sets
    (and with no older set, roc.json and roc.png without roc.svg)."""
    first = tmp_path / "first"
    _full_disk_for(monkeypatch, "roc.svg")
    assert _roc(gated, first) == 1
    assert capsys.readouterr().err == f"error: {first}/roc.svg: No space left on device\n"
    assert not {"roc.json", "roc.png", "roc.svg"} & set(os.listdir(first))
    monkeypatch.undo()
    out = tmp_path / "roc"
    assert _roc(gated, out) == 0
    old = _older_set(out)
    _full_disk_for(monkeypatch, "roc.svg")
    assert _roc(gated, out) == 1
    assert capsys.readouterr().err.endswith(f"error: {out}/roc.svg: No space left on device\n")
    monkeypatch.undo()
    assert _files(out) == old
    assert not any(p.name.startswith(STAGING_PREFIX) for p in out.iterdir())


def test_an_exception_after_the_first_rename_of_roc_leaves_no_marker(
    gated, tmp_path, capsys, monkeypatch
):
    """Ctrl-C in the middle of the commit: roc.json (renamed last) is gone with the older
    set, never beside the newer figures; the staging folder is removed, and the next roc
    writes the whole set."""
    out = tmp_path / "roc"
    assert _roc(gated, out) == 0
    new = _files(out)
    _older_set(out)
    real = os.replace

    def replace(src, dst, **kwargs):
        real(src, dst, **kwargs)
        if Path(dst).parent == out and Path(dst).name.startswith("roc."):
            raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", replace)
    assert _roc(gated, out) == 130
    monkeypatch.undo()
    left = _files(out)
    assert "roc.json" not in left and left["roc.png"] == new["roc.png"]
    assert left["roc.svg"] == b"older svg"
    assert not any(p.name.startswith(STAGING_PREFIX) for p in out.iterdir())
    capsys.readouterr()
    assert _roc(gated, out) == 0
    assert _files(out) == {**left, **new}
    assert capsys.readouterr().out.splitlines()[-1] == (f"wrote {out}/: roc.png, roc.svg, roc.json")


def test_the_python_apis_run_roc_writes_the_same_set(gated, tmp_path, monkeypatch):
    """Was: ``illusion.studies.roc.run_roc`` (the Python API) wrote roc.json, roc.png and
    roc.svg one by one, only the command line through a FileSet: a full disk at roc.svg left
    the new roc.json and roc.png beside the older roc.svg. Now the command line calls it, and
    both commit one set, roc.json last."""
    from illusion import load_scenario
    from illusion.studies.roc import ROC_FILES, ROC_MARKER, roc_study, run_roc

    assert ROC_FILES == ("roc.json", "roc.png", "roc.svg") and ROC_MARKER == "roc.json"
    study = roc_study(load_scenario(gated), 1)
    out = tmp_path / "roc"
    done = run_roc(study, out, workers=1)
    assert done.written == [out / "roc.png", out / "roc.svg", out / "roc.json"]
    new = _files(out)
    cli = tmp_path / "cli"
    assert _roc(gated, cli) == 0
    assert {n: _files(cli)[n] for n in ROC_FILES} == {n: new[n] for n in ROC_FILES}
    old = _older_set(out)
    _full_disk_for(monkeypatch, "roc.svg")
    with pytest.raises(OSError) as err:
        run_roc(study, out, workers=1)
    monkeypatch.undo()
    assert Path(err.value.filename).name == "roc.svg" and "No space left" in err.value.strerror
    assert _files(out) == old
    assert not any(p.name.startswith(STAGING_PREFIX) for p in out.iterdir())
    run_roc(study, out, workers=1)
    assert _files(out) == new


# ---------------------------------------------------------------------------------------------
# sweep


def test_a_sweeps_summary_and_figures_are_one_set(tmp_path, monkeypatch):
    """``summary.json`` and the figures are recomputed from ``results.csv`` and committed
    together: a full disk at the last figure leaves the older summary and figures (here
    marked by hand), then a summary that succeeds replaces every one of them."""
    from illusion.sweeps.command import SUMMARY_FILES, load_sweep, run_sweep, summarise_folder

    from .test_sweep import write_sweep

    spec = {"grid": {"receiver.gain": [0.3, 0.5]}}
    sweep = load_sweep(write_sweep(tmp_path / "spec", spec))
    out = tmp_path / "out"
    run_sweep(sweep, out, workers=1)
    figures = sorted(p.name for p in out.iterdir() if p.name in SUMMARY_FILES)
    assert "summary.json" in figures and "distributions.svg" in figures
    # Every file the summary writes is a member of its set (none escapes the commit).
    assert {p.name for p in out.iterdir()} - set(SUMMARY_FILES) <= {
        "results.csv",
        "sweep.json",
        ".lock",
    }
    for name in figures:
        (out / name).write_text(f"older {name}")
    with monkeypatch.context() as m:
        _full_disk_for(m, "distributions.svg")
        with pytest.raises(OSError):
            summarise_folder(sweep, out)
    assert {n: (out / n).read_text() for n in figures} == {n: f"older {n}" for n in figures}
    assert not [p for p in out.iterdir() if p.name.startswith(STAGING_PREFIX)]
    summary = summarise_folder(sweep, out)
    assert json.loads((out / "summary.json").read_text()) == summary
    assert all(not (out / n).read_bytes().startswith(b"older") for n in figures)


# ---------------------------------------------------------------------------------------------
# every full disk names its file


def _no_space(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")  # as a flush or close raises it


def test_a_full_disk_under_a_sweeps_rows_names_results_csv(tmp_path, monkeypatch, capsys):
    """Found by the red team: ``roc`` on a full disk said ``error: No space left on device``:
    the rows' file is held open, and its fsync (or its close) named no file."""
    real_fsync = os.fsync

    def fsync(fd):  # the disk fills under the rows' file only; its fsync names no file
        if os.readlink(f"/proc/self/fd/{fd}").endswith("/results.csv"):
            _no_space()
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    out = tmp_path / "roc"
    assert main(["roc", "noise-naive", "--runs", "2", "--quiet", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {out}/results.csv: No space left on device"]


def test_a_full_disk_under_an_animation_names_it(tmp_path, monkeypatch, capsys):
    """PIL's close on a full disk names no file either: the GIF is named."""
    import illusion.viz.animate as animate

    monkeypatch.setattr(animate, "_write_gif", _no_space)
    out = tmp_path / "run"
    assert main(["run", "paper-lqr", "--quiet", "--animate", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {out}/trajectory.gif: No space left on device"]
    assert not out.exists() or not (out / "run.json").exists()
