"""Egocentric data: transforms, dataset readers, weak labels, the grain pipeline.

Records and batches follow docs/architecture.md. Import heavy pieces from their modules
(`egohmr_jax.data.pipeline`, `egohmr_jax.data.transforms`, ...); this package namespace only
re-exports the names most callers need.
"""

from __future__ import annotations

# The ten ECHP actions; `action` in records indexes this tuple (-1 when unknown).
ACTIONS: tuple[str, ...] = (
    "squatting",
    "walking",
    "dancing",
    "stretching",
    "waving",
    "boxing",
    "kicking",
    "touching",
    "clamping",
    "knocking",
)


def action_index(name: str | None) -> int:
    """Index of an action name in ACTIONS (case-insensitive); -1 for None/"" or unknown."""
    if not name:
        return -1
    key = str(name).strip().lower()
    return ACTIONS.index(key) if key in ACTIONS else -1


from egohmr_jax.data.pipeline import (  # noqa: E402  (ACTIONS must exist before readers import it)
    AugmentConfig,
    DataConfig,
    make_loader,
    make_source,
    records_to_batch,
)

__all__ = [
    "ACTIONS",
    "action_index",
    "AugmentConfig",
    "DataConfig",
    "make_loader",
    "make_source",
    "records_to_batch",
]
