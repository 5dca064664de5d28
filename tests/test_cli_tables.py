"""Each CLI registers its commands from one table, before ``__main__`` runs:
``python -m rigctl.cli run --help`` once failed with "invalid choice"."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from identify import cli as identify_cli
from rigctl import cli as rigctl_cli


def _help(*argv):
    return subprocess.run([sys.executable, *argv, "--help"], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("entry", [["-m", "rigctl.cli"], ["-m", "rigctl"]])
@pytest.mark.parametrize("command", ["run", "check"])
def test_rigctl_subcommand_help_through_python_m(entry, command):
    r = _help(*entry, command)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"usage: rigctl {command} ")
    assert rigctl_cli.COMMANDS[command].HELP.split(",")[0] in " ".join(r.stdout.split())
    assert "invalid choice" not in r.stderr


def test_rigctl_table_is_the_parser():
    sub = next(a for a in rigctl_cli.build_parser()._actions
               if isinstance(a, argparse._SubParsersAction))
    assert list(sub.choices) == list(rigctl_cli.COMMANDS)
    assert list(rigctl_cli.COMMANDS) == ["sim", "info", "export", "monitor", "recover", "run",
                                         "check", "rig-template"]
    for name, command in rigctl_cli.COMMANDS.items():
        assert sub.choices[name].get_default("func") is command.run


def test_python_m_rigctl_cli_reports_a_usage_error_as_one_line(tmp_path):
    # Run as __main__, the module must still catch the UsageError the
    # commands raise (one class, in rigctl.errors), not show a traceback.
    missing = tmp_path / "none.h5"
    r = subprocess.run([sys.executable, "-m", "rigctl.cli", "info", str(missing)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [f"rigctl: {missing}: file not found"]


@pytest.mark.parametrize("entry", [["-m", "identify.cli"], ["-m", "identify"]])
@pytest.mark.parametrize("command", ["fit", "plate-example", "verify"])
def test_identify_subcommand_help_through_python_m(entry, command):
    r = _help(*entry, command)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"usage: identify {command} ")


def test_identify_table_is_the_parser():
    sub = next(a for a in identify_cli.build_parser()._actions
               if isinstance(a, argparse._SubParsersAction))
    assert list(sub.choices) == ["fit", "map", "explain", "synth", "plate-example", "update",
                                 "batch", "trend", "verify"]
    assert list(sub.choices) == list(identify_cli.COMMANDS)
    for name, command in identify_cli.COMMANDS.items():
        assert sub.choices[name].get_default("func") is command.run
        assert command.HELP and "\n" not in command.HELP
