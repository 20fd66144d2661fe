"""Records of the bilevel controller (stackelberg.py): its objective, the warm start one step
hands the next, and the walk's intermediate results."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .human import HumanPlan
from .pieces import Pattern, PieceMaps


def bilevel_objective(svo: float, tracking_cost: float, v_human: np.ndarray,
                      speed_limit_mps: float) -> float:
    """The AV's cost, eq. 7: cos(phi) C_e + sin(phi) C_c with C_c = sum (v_L - v_H[k])^2 over
    the human's speeds v_H[1..N], given C_e (``AVQP.tracking_cost``)."""
    c_c = float(np.sum((speed_limit_mps - v_human) ** 2))
    return float(np.cos(svo) * tracking_cost + np.sin(svo) * c_c)


# The previous-shifted rung serves at most this many steps in a row (0.5 s); then the egoistic
# plan. Without the cap an AV whose model of the human is violated by what it observes (HV0
# closer than the believed d_s, so every best response is soft) replayed a standstill plan
# forever behind a PV that drove away (found in the model-mismatch study, issue 11).
MAX_SHIFTED_STEPS = 5


@dataclass(frozen=True)
class WarmStart:
    """What one control step hands the next. ``pattern``: where the next step starts (already
    shifted), None to start from the egoistic plan's best response. ``on_kink``: the last
    solved step ended in the walk (its optimum on a kink of the best response), so the next
    step walks instead of running the fixed point; a fallback step keeps it. ``previous_u``:
    the last applied plan (the previous-shifted rung); ``shifted_steps``: how many steps in a
    row it has already been shifted (the rung is used for at most ``MAX_SHIFTED_STEPS``)."""

    pattern: Pattern | None = None
    on_kink: bool = False
    previous_u: np.ndarray | None = None
    shifted_steps: int = 0


@dataclass(frozen=True)
class PieceSolution:
    """The walk's result: the best piece optimum u, its pattern and maps, its bilevel cost, the
    piece QPs solved, whether the AV bounds were softened, and (when the cap stopped the walk)
    the pattern it would have visited next."""

    u: np.ndarray
    pattern: Pattern
    maps: PieceMaps
    cost: float
    iterations: int
    softened: bool
    next_piece: Pattern | None = None


@dataclass(frozen=True)
class Candidate:
    """A plan whose human response a piece predicts, with its certificate (the independent
    re-solve), and where the next step resumes: ``resume`` (before the shift) and whether that
    is a walk (``on_kink``). ``best_iterate``: the plan is the fixed point's best iterate."""

    u: np.ndarray
    predicted_u_human: np.ndarray
    av_states: np.ndarray
    certificate: HumanPlan
    softened: bool
    resume: Pattern
    on_kink: bool
    best_iterate: bool = False

    @property
    def fallback(self) -> str:
        return "best-iterate" if self.best_iterate else ("soft-bounds" if self.softened else "")


@dataclass(frozen=True)
class Iterate:
    """A plan with its certified best response and its bilevel cost at that response."""

    cost: float
    u: np.ndarray
    av_states: np.ndarray
    certificate: HumanPlan
    softened: bool
