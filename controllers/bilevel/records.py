"""The records the bilevel search passes around: one certified plan, the walk's result and its
queue, the warm start one step hands the next, and the controller's counters."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..human import HumanPlan
from ..patterns import Pattern, Region
from ..pieces import PieceMaps


@dataclass(frozen=True)
class CertifiedPlan:
    """An AV plan with its certified best response (``certificate``) and its bilevel cost at
    that response (eq. 7).

    ``predicted_u_human``: the prediction of the piece the plan was found on (None for an
    iterate not yet tied to a piece); ``br_error`` compares it with the certificate.
    ``next_start``: the pattern the next control step starts from, ``on_kink``: whether that
    is a walk (the optimum sat on a kink of the best response). ``best_iterate``: the plan is
    the fixed point's best iterate; ``converged``: False when the walk stopped at its cap
    with a descending piece still to try (``next_start``)."""

    u: np.ndarray
    av_states: np.ndarray
    certificate: HumanPlan
    cost: float
    softened: bool
    predicted_u_human: np.ndarray | None = None
    next_start: Pattern | None = None
    on_kink: bool = False
    best_iterate: bool = False
    converged: bool = True

    @property
    def fallback(self) -> str:
        """The ladder's name for how this plan was reached ('' for the plain search)."""
        return "best-iterate" if self.best_iterate else ("soft-bounds" if self.softened else "")


@dataclass(frozen=True)
class Crossing:
    """A single-row crossing of a region row, queued by the walk and made only when tried:
    the pattern across row ``row`` of ``region`` (the piece of ``pattern``, multipliers
    ``duals``)."""

    region: Region
    pattern: Pattern
    duals: np.ndarray
    row: int

    def target(self) -> Pattern:
        one = np.zeros(self.duals.shape[0], dtype=bool)
        one[self.row] = True
        return self.region.crossed(self.pattern, self.duals, one)


@dataclass(frozen=True, eq=False)
class WalkState:
    """Where a walk stopped by its cap resumes: the pieces still queued after its next one and
    the keys of the patterns it has visited."""

    queue: list[Pattern | Crossing]
    visited: set[bytes]


@dataclass(frozen=True)
class WalkResult:
    """A walk's best piece optimum: inputs u, its pattern and maps, its bilevel cost, the
    piece QPs solved, whether the AV bounds were softened, and (when the cap stopped the
    walk) the pattern it would have visited next with the state to resume from."""

    u: np.ndarray
    pattern: Pattern
    maps: PieceMaps
    cost: float
    iterations: int
    softened: bool
    next_piece: Pattern | None = None
    state: WalkState | None = field(default=None, repr=False)


@dataclass(frozen=True)
class SearchOutcome:
    """A search's plan (None: go down the fallback ladder) and the piece QPs it solved."""

    plan: CertifiedPlan | None
    piece_qps: int


@dataclass(frozen=True)
class WarmStart:
    """What one control step hands the next (state carried across steps).

    ``pattern``: where the next step starts (None: from the egoistic plan's best response);
    ``on_kink``: the last solved step ended in the walk, so the next step walks first (a
    fallback step keeps it); ``previous_u``: the last applied plan (the previous-shifted
    rung) and ``shifted_steps`` how many steps in a row it has been shifted; ``egoistic``:
    the egoistic plan's best-response pattern, shifted (DAQP's next starting working set);
    ``expected``: the AV's and the human's states (2, 3) the plan predicts for the next step
    (a step that observes others is a jump: ``starts.stale``)."""

    pattern: Pattern | None = None
    on_kink: bool = False
    previous_u: np.ndarray | None = None
    shifted_steps: int = 0
    egoistic: Pattern | None = None
    expected: np.ndarray | None = None


@dataclass
class ControllerStats:
    """Counters since construction or ``reset()`` (diagnostics: the bench reports them)."""

    plans: int = 0
    rejected_walks: int = 0
    relaxations: int = 0        # times the believed d_s was relaxed to the observed gap
    speed_relaxations: int = 0  # times the believed v_max was relaxed to the observed speed
    stale_starts: int = 0       # warm starts dropped because the state jumped
    certificates: dict[str, int] = field(
        default_factory=lambda: {"kkt": 0, "re-solve": 0})

    def reset(self) -> None:
        """Zero every counter (in place: holders of ``certificates`` see the zeros)."""
        self.plans = 0
        self.rejected_walks = 0
        self.relaxations = 0
        self.speed_relaxations = 0
        self.stale_starts = 0
        self.certificates.update({"kkt": 0, "re-solve": 0})
