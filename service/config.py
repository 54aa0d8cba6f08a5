"""Settings for the daemon and the offline tools: a TOML file plus ``SEMSLAM_*`` environment variables.

One section per layer. Each layer owns its own section's fields; ``Settings`` only composes them.
Environment variables use ``__`` between section and field, e.g. ``SEMSLAM_STORAGE__DATABASE_URL``.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class CoreSettings(_Section):
    """The thesis pipeline (semslam_core)."""

    grid_cols: int = Field(8, ge=1, le=64, description="patch grid columns (thesis: 8)")
    grid_rows: int = Field(5, ge=1, le=64, description="patch grid rows (thesis: 5)")
    channels: list[str] = Field(default_factory=lambda: ["tamura"], description="patch signature channels")
    vigilance: float = Field(0.885, gt=0.0, le=1.0, description="Fuzzy ART vigilance rho (thesis: 0.885)")
    choice_alpha: float = Field(1e-6, gt=0.0, description="Fuzzy ART choice parameter alpha")
    learning_beta: float = Field(1.0, gt=0.0, le=1.0, description="Fuzzy ART learning rate beta")
    place_threshold: float = Field(5.0, ge=0.0, le=10.0, description="similarity score below which a new place starts")
    size_weight: float = Field(1.0, ge=0.0, le=1.0)
    quadrant_weight: float = Field(1.0, ge=0.0, le=1.0)
    relationship_weight: float = Field(1.0, ge=0.0, le=1.0)


class RevisitSettings(_Section):
    """Revisit (loop-closure) detection. Fields are added by the revisit layer."""

    enabled: bool = True


class StorageSettings(_Section):
    """Where the map lives."""

    database_url: str = Field("sqlite:///semslam.db", description="SQLAlchemy URL (sqlite:/// or postgresql+psycopg://)")


class ZenohSettings(_Section):
    """The Zenoh session(s) of the daemon."""

    mode: str = Field("peer", pattern="^(peer|client|router)$")
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = Field(default_factory=list)
    multicast_scouting: bool = False
    extra_json5: str = Field("", description="extra Zenoh config (JSON5 object) merged over the above")


class HttpSettings(_Section):
    """The operators' HTTP API and web viewer."""

    enabled: bool = True
    host: str = "127.0.0.1"
    port: int = Field(8080, ge=0, le=65535)


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="SEMSLAM_", env_nested_delimiter="__", extra="forbid")

    core: CoreSettings = Field(default_factory=CoreSettings)
    revisit: RevisitSettings = Field(default_factory=RevisitSettings)
    storage: StorageSettings = Field(default_factory=StorageSettings)
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings)
    http: HttpSettings = Field(default_factory=HttpSettings)

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        # Environment variables override the TOML file, which is passed as init arguments.
        return env_settings, init_settings


def load_settings(path: str | Path | None = None, **overrides: Any) -> Settings:
    """Read settings from a TOML file (optional), then ``SEMSLAM_*`` variables; raise ``ValueError`` with a
    message that names the file and the bad field when validation fails."""
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except FileNotFoundError:
            raise ValueError(f"config file not found: {p}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{p}: not valid TOML: {exc}") from None
    for section, values in overrides.items():
        data.setdefault(section, {}).update(values)
    try:
        return Settings(**data)
    except Exception as exc:  # pydantic.ValidationError: re-raise with the file named
        where = f"{path}: " if path else ""
        raise ValueError(f"{where}invalid configuration:\n{exc}") from None
