"""The command line's user-facing edges: --version, quiet third-party logs, `evaluate` refusing a truth file that
does not match, `replay` failing without a subscriber, read-only commands refusing a missing map."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import zenoh

from service import cli
from service.config import ZenohSettings
from service.zenoh_session import build_config, frames_key
from tests.conftest import REPO, free_port
from tests.service._sequence import write_sequence


def _semslam(*argv: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "service.cli", *argv], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def test_version():
    out = _semslam("--version")
    assert out.returncode == 0
    assert out.stdout.startswith("semslam 0.") and "eclipse-zenoh 1." in out.stdout


def test_default_log_level_has_no_third_party_info_lines(tmp_path):
    """Importing faiss (the revisit index) logs its CPU-feature probing at INFO: not shown by default, shown at -vv."""
    script = ("import sys, logging; from service.cli import configure_logging; configure_logging(int(sys.argv[1])); "
              "import faiss; logging.getLogger('service.x').info('own info line')")
    quiet = subprocess.run([sys.executable, "-c", script, "0"], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert quiet.returncode == 0
    assert "faiss" not in quiet.stderr and "ModuleNotFoundError" not in quiet.stderr
    assert "own info line" in quiet.stderr  # semslam's own INFO lines stay
    loud = subprocess.run([sys.executable, "-c", script, "2"], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert "faiss.loader" in loud.stderr


def _results(path, frames, candidate_of):
    lines = []
    for f in frames:
        c = candidate_of.get(f)
        cands = [{"frame": c, "place_id": 1, "score": 1.0}] if c is not None else []
        lines.append({"frame": f, "source": f"{f}.png", "place_id": 1, "new_place": f == 0, "similarity": 7.0,
                      "revisit": None, "candidates": cands})
    path.write_text("".join(json.dumps(x) + "\n" for x in lines))


def test_evaluate_refuses_truth_that_does_not_match(tmp_path, capsys):
    res = tmp_path / "r.jsonl"
    _results(res, range(40), {30: 5, 31: 6, 35: 12})
    pr, sim = tmp_path / "pr.png", tmp_path / "sim.png"
    argv = ["evaluate", str(res), "--pr-plot", str(pr), "--similarity-plot", str(sim), "--json"]
    good = tmp_path / "good.csv"
    good.write_text("frame,match\n30,5\n31,6\n35,11\n")
    assert cli.main([*argv, "--truth", str(good)]) == 0
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert m["recall@1"] == round(2 / 3, 4)
    assert pr.is_file() and sim.is_file()
    before = pr.stat().st_mtime_ns, sim.stat().st_mtime_ns

    beyond = tmp_path / "beyond.csv"  # the truth of a longer sequence
    beyond.write_text("frame,match\n30,5\n500,7\n")
    assert cli.main([*argv, "--truth", str(beyond)]) == 2
    err = capsys.readouterr().err
    assert "does not match" in err and "beyond the results' last frame 39" in err and "500,7" in err
    disjoint = tmp_path / "disjoint.csv"  # no truth frame among the results (a wrong file)
    disjoint.write_text("frame,match\n3,1\n")
    _results(res, range(20, 40), {})
    assert cli.main([*argv, "--truth", str(disjoint)]) == 2
    assert "no truth frame is among the 20 result frames" in capsys.readouterr().err
    negative = tmp_path / "negative.csv"
    negative.write_text("frame,match\n25,-1\n")
    assert cli.main([*argv, "--truth", str(negative)]) == 2
    assert "negative frame index" in capsys.readouterr().err
    assert (pr.stat().st_mtime_ns, sim.stat().st_mtime_ns) == before  # refused: no plot overwritten

    _results(res, range(40), {30: 5})  # --restrict-truth: results of the first 40 frames of a longer run
    assert cli.main([*argv, "--truth", str(beyond), "--restrict-truth"]) == 0
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert m["frames_with_truth"] == 1 and m["recall@1"] == 1.0


def test_replay_fails_without_a_subscriber(tmp_path, capsys):
    listing = write_sequence(tmp_path / "seq", "ab")
    ep = f"tcp/127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    rc = cli.main(["replay", str(listing), "--robot", "r1", "--connect", ep, "--wait", "0.5", "--no-progress"])
    assert rc == 3 and time.monotonic() - t0 < 60
    assert "no subscriber for semslam/v1/robots/r1/frames after 0.5 s" in capsys.readouterr().err


def test_replay_fails_when_the_subscriber_goes_away(tmp_path, capsys):
    listing = write_sequence(tmp_path / "seq", "abc")
    ep = f"tcp/127.0.0.1:{free_port()}"
    got: list[int] = []
    with zenoh.open(build_config(ZenohSettings(listen=[ep]))) as session:
        sub = session.declare_subscriber(frames_key("r1"), lambda s: got.append(1))
        rc: list[int] = []
        t = threading.Thread(target=lambda: rc.append(cli.main(
            ["replay", str(listing), "--robot", "r1", "--connect", ep, "--wait", "0.5", "--fps", "20", "--loop",
             "--no-progress"])), daemon=True)
        t.start()
        deadline = time.monotonic() + 30
        while len(got) < 5 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(got) >= 5, "replay never reached the subscriber"
        sub.undeclare()
        t.join(60)
    assert not t.is_alive() and rc == [3]
    assert "no subscriber for semslam/v1/robots/r1/frames for 0.5 s after" in capsys.readouterr().err
