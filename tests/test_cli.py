"""The command line parses and lists its subcommands."""

import subprocess
import sys

from service.cli import build_parser, main


def test_help_lists_the_program():
    parser = build_parser()
    assert parser.prog == "semslam"


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "semslam" in capsys.readouterr().out


def test_entry_point_runs_as_module():
    out = subprocess.run([sys.executable, "-m", "service.cli", "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    assert "usage: semslam" in out.stdout
