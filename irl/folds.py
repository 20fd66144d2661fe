"""Cross-validation folds by driver (``fit-irl --cv K``): the events of one driver stay in one
fold, so no fold is scored on a driver its fit has seen.

Drivers are taken in the order of their first (smallest) event_id and dealt to the folds in
turn (driver i to fold i mod K). Where every driver has one event (the shared I-80 pairs: one
event per follower) this is the event folds of ``human_model.fold_of`` exactly, and the folds
say ``fold_by = "event"``; where one driver has several events, ``"driver"``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

FoldBy = Literal["driver", "event"]


@dataclass(frozen=True)
class Folds:
    """The fold index of each event (in the events' order), what the folds keep together
    (``fold_by``) and how many drivers the events have."""

    fold: tuple[int, ...]
    fold_by: FoldBy
    n_drivers: int


def driver_folds(event_ids: Sequence[int], drivers: Sequence[str] | None, k: int) -> Folds:
    """Deal the drivers of ``event_ids`` to ``k`` folds (module docstring); ``drivers`` names
    each event's driver (None: every event its own driver). Raises ``ValueError`` when there
    are fewer drivers than folds."""
    if not isinstance(k, int) or k < 2:
        raise ValueError(f"K-fold cross-validation needs K >= 2, got {k!r}")
    ids = [int(e) for e in event_ids]
    names = [f"event {e}" for e in ids] if drivers is None else [str(d) for d in drivers]
    if len(names) != len(ids):
        raise ValueError(f"driver_folds needs one driver per event: {len(names)} drivers for "
                         f"{len(ids)} events")
    first: dict[str, int] = {}
    for e, d in zip(ids, names, strict=True):
        first[d] = min(e, first.get(d, e))
    if len(first) < k:
        raise ValueError(f"{k}-fold cross-validation needs at least {k} drivers, the events "
                         f"have {len(first)}")
    order = sorted(first, key=lambda d: (first[d], d))
    slot = {d: i % k for i, d in enumerate(order)}
    fold_by: FoldBy = "driver" if len(first) < len(ids) else "event"
    return Folds(fold=tuple(slot[d] for d in names), fold_by=fold_by, n_drivers=len(first))
