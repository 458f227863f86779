"""The seeds a campaign runs its simulations with, derived from the campaign seed alone.

Candidate ``i`` is simulated on seeds from ``SeedSequence(campaign_seed, spawn_key=(0, i))``, the
held-out check on ``spawn_key=(1,)``: two disjoint streams, so the held-out draws are never ones
the search saw, and neither depends on which worker ran what or in which order results came in.
"""

from __future__ import annotations

import numpy as np

from arcsync_core.errors import ParameterError

SEARCH_STREAM = 0
HOLDOUT_STREAM = 1


def _seeds(campaign_seed: int, key: tuple[int, ...], n: int) -> list[int]:
    if campaign_seed < 0:
        raise ParameterError(f"seed: {campaign_seed} must be >= 0")
    if n < 1:
        raise ParameterError(f"seeds: {n} must be >= 1")
    state = np.random.SeedSequence(campaign_seed, spawn_key=key).generate_state(n, np.uint32)
    return [int(s) for s in state]


def candidate_seeds(campaign_seed: int, index: int, n_families: int) -> list[int]:
    """One simulation seed per plant family (``n_families``) for candidate ``index`` (>= 0)."""
    if index < 0:
        raise ParameterError(f"candidate index: {index} must be >= 0")
    return _seeds(campaign_seed, (SEARCH_STREAM, index), n_families)


def holdout_seeds(campaign_seed: int, n_families: int) -> list[int]:
    """One simulation seed per plant family for the held-out check of the best point."""
    return _seeds(campaign_seed, (HOLDOUT_STREAM,), n_families)
