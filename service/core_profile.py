"""``[core]`` settings -> ``CoreConfig``, and the record of it kept with a stored map (docs/concepts.md, "Thesis
profile vs service profile").

Every saved ART state carries ``art_record()``: the patch-signature definition its categories were learned from and
the ``[core] profile``. ``check_art_record`` refuses to continue a stored network with other signatures (another
Tamura scope, directionality form, calibration or channels): its categories would mean other textures. A state
saved before profiles were recorded was learned from the service signature (``LEGACY_SIGNATURE``).
"""

from __future__ import annotations

import logging

from semslam_core.patch_grid import PatchGrid
from semslam_core.patch_signature import SignatureConfig
from semslam_core.pipeline import CoreConfig

log = logging.getLogger(__name__)

ART_SIGNATURE_KEY, ART_PROFILE_KEY = "signature", "core_profile"
ADOPTED_FROM = "adopted_from"  # the owner whose state this one started from (storage.owners.copy_owner)
#: what a stored ART state without a record was learned from: the only signature before profiles existed
LEGACY_SIGNATURE = {"tamura_scope": "frame", "directionality": "tamura", "calibration": "ranges"}


def core_config(settings) -> CoreConfig:
    """CoreConfig from ``settings.core`` (fields the settings do not have keep CoreConfig's defaults; the
    ``profile`` is already applied to the settings' fields, service/config.py)."""
    c = settings.core
    extra = {name: getattr(c, name) for name in ("resolver_mode", "category_weight", "layout_weight",
                                                  "category_threshold", "hysteresis_frames", "memory_candidates")
             if hasattr(c, name)}
    sig = {name: getattr(c, name) for name in ("tamura_scope", "directionality", "calibration") if hasattr(c, name)}
    return CoreConfig(grid=PatchGrid(cols=c.grid_cols, rows=c.grid_rows),
                      signature=SignatureConfig(channels=tuple(c.channels), **sig), vigilance=c.vigilance,
                      alpha=c.choice_alpha, beta=c.learning_beta, place_threshold=c.place_threshold,
                      size_weight=c.size_weight, quadrant_weight=c.quadrant_weight,
                      relationship_weight=c.relationship_weight, **extra)


def check_art_record(state: dict, signature: SignatureConfig, profile: str) -> None:
    """ValueError when the stored ART network was learned from other patch signatures than ``signature`` would
    give (scope, directionality form, calibration, channels): its categories would mean other textures."""
    stored = state.get(ART_SIGNATURE_KEY) or LEGACY_SIGNATURE
    mine = signature.to_dict()
    diff = {k: (stored[k], mine[k]) for k in mine if k in stored and stored[k] != mine[k]}
    if not diff:
        return
    made = state.get(ART_PROFILE_KEY) or "service (before profiles were recorded)"
    what = ", ".join(f"{k} {a!r} (configured: {b!r})" for k, (a, b) in diff.items())
    raise ValueError(f"the stored map was made with [core] profile {made}: {what}; the configured profile is "
                     f"{profile!r}. Its ART categories would mean other textures: open it with the settings it was "
                     "made with, or start a new map")


def core_profile(settings) -> str:
    """The ``[core] profile`` of ``settings`` (logged with its explicit overrides)."""
    c = settings.core
    profile = str(getattr(c, "profile", "service"))
    overrides = c.profile_overrides() if hasattr(c, "profile_overrides") else {}
    log.info("[core] profile %s%s", profile, f", overridden: {overrides}" if overrides else "")
    return profile


def art_record(core: CoreConfig, profile: str) -> dict:
    """Saved with every ART state: what its categories were learned from."""
    return {ART_SIGNATURE_KEY: core.signature.to_dict(), ART_PROFILE_KEY: profile}
