"""``setup.sh``'s system-package step, run for real against fake system tools.

The script runs from a temporary copy with ``--system-only`` and a PATH holding only fakes:
``dpkg`` (answers from a list of installed packages), ``apt-get`` and ``sudo`` (record their
command lines; ``apt-get`` also the ``DEBIAN_FRONTEND`` it received, ``sudo`` drops the
environment as the real one does), ``id`` (the uid under test), optional ``g++`` / ``chromium``,
and a ``python3.11`` that runs the script's probes on this interpreter with a chosen include
folder and, optionally, no ``ensurepip``. Nothing is installed and no venv is made.
"""

from __future__ import annotations

import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
VERSION = f"{sys.version_info[0]}.{sys.version_info[1]}"
DEV, VENV = f"python{VERSION}-dev", f"python{VERSION}-venv"
FRONTEND = "DEBIAN_FRONTEND=noninteractive"

# The fake interpreter: the script's `-c` probes run here with sysconfig's include folder replaced
# and ensurepip hidden on request; any other use (`-m venv`, pip) is recorded as a failure.
FAKE_PYTHON = """\
import os, sys, sysconfig
if sys.argv[1:2] != ["-c"]:
    with open({log!r}, "a") as log:
        log.write("unexpected python " + " ".join(sys.argv[1:]) + "\\n")
    sys.exit(99)
paths = sysconfig.get_paths()
sysconfig.get_paths = lambda *a, **k: dict(paths, include={include!r})
if {hide_ensurepip!r}:
    sys.modules["ensurepip"] = None
code = sys.argv[2]
sys.argv = ["-c", *sys.argv[3:]]
exec(compile(code, "<string>", "exec"), {{"__name__": "__main__"}})
"""


def _executable(path: Path, text: str) -> None:
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)


class FakeMachine:
    """A temporary copy of setup.sh and the fake tools it finds on PATH."""

    def __init__(self, root: Path):
        self.root = root
        self.repo = root / "repo"
        self.repo.mkdir()
        shutil.copy2(REPO / "setup.sh", self.repo / "setup.sh")
        self.bin = root / "bin"
        self.bin.mkdir()
        self.log = root / "calls.log"
        self.log.touch()
        self.include = root / "include"
        self.include.mkdir()
        for tool in ("dirname", "env"):  # the only real programs the step needs besides the fakes
            (self.bin / tool).symlink_to(shutil.which(tool))
        _executable(self.bin / "dpkg", '#!/bin/sh\n[ "$1" = -s ] || exit 2\n'
                    'case " $FAKE_INSTALLED " in *" $2 "*) exit 0 ;; esac\nexit 1\n')
        _executable(self.bin / "id", '#!/bin/sh\n[ "$1" = -u ] && echo "$FAKE_UID"\n')
        _executable(self.bin / "apt-get", f'#!/bin/sh\necho "apt-get $* | DEBIAN_FRONTEND=${{DEBIAN_FRONTEND-unset}}" '
                                          f'>> {self.log}\n[ "$1" != update ] || exit "${{FAKE_UPDATE_RC:-0}}"\n')
        # Real sudo resets the environment (env_reset); keep only PATH so that the fakes stay found.
        _executable(self.bin / "sudo", f'#!/bin/sh\necho "sudo $*" >> {self.log}\n'
                                       f'exec {shutil.which("env")} -i PATH="$PATH" "$@"\n')

    def provide(self, *tools: str) -> None:
        for tool in tools:
            _executable(self.bin / tool, "#!/bin/sh\nexit 0\n")

    def run(self, *args: str, uid: int = 0, installed: str = "libosmesa6", headers: bool = True,
            ensurepip: bool = True, update_rc: int = 0, python: bool = True) -> subprocess.CompletedProcess[str]:
        (self.include / "Python.h").unlink(missing_ok=True)
        if headers:
            (self.include / "Python.h").write_text("/* fake */\n")
        (self.bin / "python3.11").unlink(missing_ok=True)
        if python:
            _executable(self.bin / "python3.11", f"#!{sys.executable}\n" + FAKE_PYTHON.format(
                log=str(self.log), include=str(self.include), hide_ensurepip=not ensurepip))
        env = {"PATH": str(self.bin), "FAKE_UID": str(uid), "FAKE_INSTALLED": installed,
               "FAKE_UPDATE_RC": str(update_rc), "HOME": str(self.root)}
        return subprocess.run([shutil.which("bash"), str(self.repo / "setup.sh"), "--system-only", *args],
                              env=env, capture_output=True, text=True, timeout=30)

    def calls(self) -> list[str]:
        return self.log.read_text().splitlines()


@pytest.fixture
def machine(tmp_path: Path) -> FakeMachine:
    return FakeMachine(tmp_path)


def _expected_calls(packages: str, uid: int) -> list[str]:
    """What the fakes record: apt-get with DEBIAN_FRONTEND set, behind `sudo env ...` unless root."""
    calls = []
    for command in ("update -qq", f"install -y -qq {packages}"):
        if uid != 0:
            calls.append(f"sudo env {FRONTEND} apt-get {command}")
        calls.append(f"apt-get {command} | {FRONTEND}")
    return calls


def test_root_installs_every_missing_package_with_apt_get_directly(machine: FakeMachine) -> None:
    # The recording sudo is on PATH here too: a root shell must not go through it.
    done = machine.run("--dev", uid=0, installed="", headers=False, ensurepip=False)
    assert done.returncode == 0, done.stderr
    assert machine.calls() == _expected_calls(f"libosmesa6 g++ {DEV} {VENV} chromium", uid=0)
    assert f"installing Debian packages: libosmesa6 g++ {DEV} {VENV} chromium" in done.stderr
    assert not (machine.repo / ".venv").exists()


def test_user_goes_through_sudo_and_debian_frontend_reaches_apt_get(machine: FakeMachine) -> None:
    done = machine.run("--dev", uid=1000, installed="", headers=False, ensurepip=False)
    assert done.returncode == 0, done.stderr
    # The fake sudo empties the environment: DEBIAN_FRONTEND arrives only because `env` sets it.
    assert machine.calls() == _expected_calls(f"libosmesa6 g++ {DEV} {VENV} chromium", uid=1000)


@pytest.mark.parametrize("uid", [0, 1000])
@pytest.mark.parametrize(("missing", "package"), [
    ("libosmesa6", "libosmesa6"), ("g++", "g++"), ("headers", DEV), ("ensurepip", VENV), ("chromium", "chromium")])
def test_each_missing_package_alone(machine: FakeMachine, uid: int, missing: str, package: str) -> None:
    machine.provide(*(tool for tool in ("g++", "chromium") if tool != missing))
    done = machine.run("--dev", uid=uid, installed="" if missing == "libosmesa6" else "libosmesa6",
                       headers=missing != "headers", ensurepip=missing != "ensurepip")
    assert done.returncode == 0, done.stderr
    assert machine.calls() == _expected_calls(package, uid)


@pytest.mark.parametrize("uid", [0, 1000])
def test_nothing_missing_calls_no_apt_get(machine: FakeMachine, uid: int) -> None:
    machine.provide("g++", "chromium")
    for args in ((), ("--dev",)):
        done = machine.run(*args, uid=uid)
        assert done.returncode == 0, done.stderr
        assert done.stderr == ""
    assert machine.calls() == []


def test_no_python_at_all_installs_debian_python(machine: FakeMachine) -> None:
    machine.provide("g++")
    done = machine.run(uid=0, python=False)
    assert done.returncode == 0, done.stderr
    assert machine.calls() == _expected_calls("python3 python3-dev python3-venv", uid=0)


def test_chromium_only_with_dev(machine: FakeMachine) -> None:
    machine.provide("g++")
    assert machine.run(uid=0).returncode == 0
    assert machine.calls() == []


def test_user_without_sudo_gets_one_line_naming_the_packages(machine: FakeMachine) -> None:
    machine.provide("chromium")
    (machine.bin / "sudo").unlink()
    done = machine.run("--dev", uid=1000)
    assert done.returncode == 1
    assert done.stderr.splitlines()[-1] == "setup.sh: missing Debian packages g++: run this as root or install sudo"
    assert machine.calls() == []


def test_failed_apt_get_update_stops_the_script(machine: FakeMachine) -> None:
    done = machine.run(uid=0, update_rc=100)
    assert done.returncode == 100
    assert machine.calls() == _expected_calls("g++", uid=0)[:1]  # no install after a failed update


def test_unknown_option_is_refused(machine: FakeMachine) -> None:
    done = machine.run("--devv")
    assert done.returncode == 2
    assert "unknown option '--devv'" in done.stderr
    assert machine.calls() == []

