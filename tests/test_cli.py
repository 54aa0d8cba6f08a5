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


def test_native_thread_pools_are_limited_to_one_thread_unless_configured():
    """Every command runs numpy's BLAS (and OpenMP) with one thread per pool: the daemon parallelises by robot;
    SEMSLAM_BLAS_THREADS overrides it."""
    import os

    code = ("from service import cli; n = cli.limit_native_threads(); import threadpoolctl; "
            "pools = threadpoolctl.threadpool_info(); assert pools; "
            "print(n, sorted({p['num_threads'] for p in pools}))")
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS") and k != "SEMSLAM_BLAS_THREADS"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.split("\n")[0] == "1 [1]", out.stderr
    out = subprocess.run([sys.executable, "-c", code], env={**env, "SEMSLAM_BLAS_THREADS": "2"},
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.split("\n")[0] == "2 [2]", out.stderr
