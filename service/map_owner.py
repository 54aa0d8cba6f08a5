"""Which owner a daemon's per-daemon state (Fuzzy ART network, patch memory) lives under (docs/storage.md,
"Several daemons on one database").

- ``daemon.daemon_id`` set: that id is the owner. Another live daemon holding it (PostgreSQL advisory lock,
  ``MapStore.lock_owner``) is a configuration error: ``OwnerInUseError``, the daemon does not start.
- not set: ``default``, the owner single-process use (``run-sequence``, one daemon) has always used, so an existing
  map opens unchanged. When another live daemon holds ``default``, this daemon uses its generated id instead
  (logged): two unconfigured daemons never share one ART network.
- adoption: an owner other than ``default`` with no stored state starts from a copy of the map's ``default`` state
  (``MapStore.copy_owner_state``; the copy records ``adopted_from``): the categories the map was built with. Each
  daemon's network evolves on its own from then on; ``default`` itself is left as it was.
"""

from __future__ import annotations

import logging

log = logging.getLogger(__name__)

DEFAULT_OWNER = "default"


class OwnerInUseError(RuntimeError):
    """The configured daemon id is the owner of another live daemon's state on this map."""


def claim_owner(store, settings, daemon_id: str) -> str:
    """The owner this daemon's Mapper uses (held for the store's life), adopting ``default``'s state if new."""
    configured = getattr(getattr(settings, "daemon", None), "daemon_id", None)
    owner = configured or DEFAULT_OWNER
    if getattr(store, "read_only", False) or not hasattr(store, "lock_owner"):
        return owner  # localization mode: nothing is written
    if not store.lock_owner(owner):
        if configured:
            raise OwnerInUseError(f"daemon id {owner!r} is in use by another live daemon on {store.url}: every daemon "
                             "sharing a map needs its own daemon.daemon_id")
        log.warning("owner %r is held by another live daemon on this map: this daemon keeps its state under its "
                    "own id %r (set daemon.daemon_id to keep it across restarts)", owner, daemon_id)
        owner = daemon_id
        if not store.lock_owner(owner):
            raise OwnerInUseError(f"owner {owner!r} is in use by another live daemon on {store.url}")
    if owner != DEFAULT_OWNER and store.load_art_state(owner) is None and \
            store.load_art_state(DEFAULT_OWNER) is not None and store.copy_owner_state(DEFAULT_OWNER, owner):
        log.info("owner %r: no state of its own yet, started from a copy of the map's %r state", owner,
                 DEFAULT_OWNER)
    return owner
