"""Fixtures shared by every test folder."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED = Path(os.environ.get("SEMSLAM_SHARED", REPO.parent / "shared"))
DATASETS = SHARED / "datasets"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def tcp_port() -> int:
    return free_port()


@pytest.fixture(scope="session")
def datasets_dir() -> Path:
    """``../shared/datasets``; tests that need it are skipped (visibly) when it is absent."""
    if not (DATASETS / "corridor" / "sequence.txt").is_file():
        pytest.skip(f"shared datasets not found at {DATASETS}")
    return DATASETS
