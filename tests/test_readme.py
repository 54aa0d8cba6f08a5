"""README.md is assembled from docs/readme/*.md and starts with the two commands of a fresh machine."""

import subprocess
import sys

from tests.conftest import REPO


def test_readme_is_up_to_date_with_its_parts():
    out = subprocess.run([sys.executable, str(REPO / "scripts" / "build_readme.py"), "--check"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr


def test_readme_starts_with_the_two_commands():
    lines = [ln for ln in (REPO / "README.md").read_text().splitlines() if ln.startswith("bash scripts/")]
    assert lines[:2] and lines[0].startswith("bash scripts/demo.sh") and lines[1].startswith("bash scripts/test.sh")
    for script in ("scripts/demo.sh", "scripts/test.sh", ".ci/run"):
        assert (REPO / script).is_file()
    assert "scripts/test.sh" in (REPO / ".ci" / "run").read_text()
