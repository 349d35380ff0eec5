"""The set-up of `make test` on a fresh machine: its Debian packages (.ci/system-packages)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

from .conftest import ROOT

SCRIPT = ROOT / ".ci" / "system-packages"


def _bin(tmp_path: Path, *fake: str) -> Path:
    """A PATH with only the tools the script uses (no apt-get), and ``fake`` commands."""
    folder = tmp_path / "bin"
    folder.mkdir()
    for tool in ("sh", "id", "echo", "true"):
        found = shutil.which(tool)
        if found:
            (folder / tool).symlink_to(found)
    for name in fake:
        (folder / name).write_text("#!/bin/sh\nexit 0\n")
        (folder / name).chmod(0o755)
    return folder


def _script(path: Path, *packages: str) -> subprocess.CompletedProcess:
    env = {"PATH": str(path), "HOME": os.environ.get("HOME", "/")}
    return subprocess.run(
        [str(path / "sh"), str(SCRIPT), *packages], env=env, capture_output=True, text=True
    )


def test_missing_packages_without_apt_stop_with_one_line(tmp_path):
    proc = _script(_bin(tmp_path), "chromium", "ffmpeg")
    assert proc.returncode == 1 and proc.stdout == ""
    assert proc.stderr == (
        "error: missing system package(s): chromium ffmpeg; install them "
        "(Debian: sudo apt-get install chromium ffmpeg) and rerun\n"
    )


def test_packages_that_are_there_need_nothing(tmp_path):
    proc = _script(_bin(tmp_path, "chromium", "ffmpeg"), "chromium", "ffmpeg")
    assert (proc.returncode, proc.stdout, proc.stderr) == (0, "", "")


def test_make_test_installs_them_before_any_test():
    """`make test`'s first step is the Debian packages the tests need; .ci/run is make test."""
    dry = subprocess.run(
        ["make", "-n", "-B", "test"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.splitlines()
    setup = [i for i, line in enumerate(dry) if "system-packages chromium ffmpeg" in line]
    tests = [i for i, line in enumerate(dry) if "-m pytest" in line]
    assert setup and tests and setup[0] < tests[0]
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert [line for line in ci if line and not line.startswith(("#", "set ", "cd "))] == [
        "make test"
    ]
