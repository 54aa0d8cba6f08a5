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


def test_help_lists_every_subcommand(capsys):
    import pytest

    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    listed = capsys.readouterr().out
    for name in ("serve", "replay", "run-sequence", "evaluate", "simulate", "export", "demo"):
        assert name in listed
