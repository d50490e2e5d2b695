"""The command line: help reads like a manual, bad input exits 2 with a message and no
traceback."""

import subprocess
import sys


def _run(*args):
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args],
                          capture_output=True, text=True, timeout=120)


def test_help_lists_the_commands():
    r = _run("--help")
    assert r.returncode == 0
    assert "build" in r.stdout and "demo" in r.stdout
    r = _run("build", "--help")
    assert r.returncode == 0 and "--preset" in r.stdout and "validate" in r.stdout


def test_bad_arguments_exit_2_without_traceback():
    for args in (("build", "--preset", "remus"), ("frobnicate",), ()):
        r = _run(*args)
        assert r.returncode == 2, (args, r.returncode)
        assert "Traceback" not in r.stderr
    r = _run("build", "--preset", "remus")
    assert "invalid choice: 'remus'" in r.stderr and "mares" in r.stderr
