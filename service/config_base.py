"""The pieces every settings module shares (``service.config`` re-exports them)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated

from pydantic import AfterValidator, BaseModel, ConfigDict

#: A robot id (or daemon id) is one Zenoh key chunk: no ``/``, no wildcards, never starting with ``@``.
ROBOT_ID_PATTERN = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}")


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _existing_file(value: str) -> str:
    if not Path(value).is_file():
        raise ValueError(f"no such file: {value}")
    return value


#: a path that must name an existing file when the settings are loaded
File = Annotated[str, AfterValidator(_existing_file)]
