"""Every tuning knob of the Stackelberg controller, in one frozen record."""

from __future__ import annotations

from dataclasses import dataclass, fields


@dataclass(frozen=True)
class StackelbergSettings:
    """Tuning of the bilevel controller's search (``StackelbergController(settings=...)``).

    The defaults are the project's; each field names its unit. The search itself is
    described in ``controllers.bilevel.controller``; the starts in ``starts``.
    """

    max_piece_iterations: int = 30
    """Cap on the piece QPs of one walk (a safeguard: a walk normally stops at a piece whose
    optimum is interior to its region or where no adjacent piece descends)."""
    fixed_point_iterations: int = 3
    """Rounds of the fixed point over patterns before the walk takes over."""
    converged_tol_mps2: float = 1e-7
    """m/s^2: a piece's prediction within this of the certified best response is converged."""
    walk_accept_tol_mps2: float = 1e-5
    """m/s^2: a walk result whose prediction is off its certificate by more is rejected."""
    descent_tol: float = 1e-6
    """Relative: a next piece must lower the bilevel cost by more than this to be taken."""
    bind_tol: float = 1e-6
    """A region row binds when |multiplier| exceeds this times (1 + max |q|)."""
    adjacent_tries: int = 1
    """Single-row crossings tried where crossing all binding rows does not descend."""
    shift_pv_tol_mps: float = 0.2
    """m/s: the PV's preview changing by more over the horizon counts as speeds changing."""
    shift_accel_tol_mps2: float = 0.1
    """m/s^2: the AV accelerating by more counts as speeds changing."""
    probe_delays: tuple[int, ...] = (2, 1, 3)
    """Delays (steps) of the last pattern tried by a probe, in turn after each loss."""
    probe_steps: int = 8
    """Every this many steps a probe walks from the last pattern delayed."""
    alt_max_qps: int = 4
    """Piece QPs of a second walk before it is compared with the first."""
    screen_steps: int = 4
    """Every this many steps the egoistic start is screened."""
    cold_kink_walks: int = 10
    """A cold search's walks from patterns next to its plan's in time (``starts.cold_starts``:
    all switches a step later or earlier, one switch moved, a run bridged or dropped): at most
    this many (0: none)."""
    cold_first_plan: bool = True
    """The first plan since construction or ``reset`` takes the extra starts too (always the
    cold search beside a stale warm start does): with one start, 2 of 50 (8 of 300) random
    reset plans were improvable by a nested SLSQP by up to 1.8% (2.5%); with these, none by more
    than 1e-4 (``bench/cold_starts.py``), for a reset plan's CPU median 2.5 -> 3.0 ms. False
    gives the one-start first plan of before."""
    max_shifted_steps: int = 5
    """Steps in a row the previous-shifted fallback may serve (then the egoistic plan)."""
    kkt_tol: float = 1e-9
    """Relative KKT residual (to 1 + max |q|) up to which a piece's prediction is certified."""
    region_tol: float = 1e-9
    """Slack of a region membership test on unit-norm rows."""
    relax_standstill_gap: bool = True
    """Relax the believed d_s when the human keeps a smaller gap (``StackelbergController``:
    the human model stays consistent with what is observed)."""
    relax_tolerance_m: float = 0.01
    """m: an observed gap this far below the believed d_s triggers the relaxation."""
    relax_step_m: float = 0.01
    """m: the relaxed d_s is a multiple of this (a few rebuilds per run, not one a step)."""
    relax_margin_m: float = 0.02
    """m: the relaxed d_s lies at least this far below the observed gap."""
    relax_floor_m: float = 0.5
    """m: the relaxed d_s never goes below this."""
    relax_speed_bound: bool = True
    """Relax the believed v_max when the human drives faster (``relaxation``)."""
    relax_speed_tolerance_mps: float = 0.01
    """m/s: an observed speed this far above the believed v_max triggers the relaxation."""
    relax_speed_step_mps: float = 0.5
    """m/s: the relaxed v_max is a multiple of this (a rebuild every 0.5 m/s, not a step)."""
    relax_speed_margin_mps: float = 0.1
    """m/s: the relaxed v_max lies at least this far above the human's coasting speed."""
    stale_gap_m: float = 2.0
    """m: an observed gap this far from the one the last plan predicted is a jump (the warm
    start is dropped)."""
    stale_speed_mps: float = 1.0
    """m/s: likewise for the speeds."""
    hessian_cache: int = 1024
    """Piece Hessians kept by the bilevel cost (by pattern key)."""
    limit_blas_threads: bool = True
    """plan() runs with one BLAS thread (the matrices are 30-120 wide: threads only add
    wake-up latency)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "probe_delays":
                if not value or any(int(d) != d or d < 1 for d in value):
                    raise ValueError(f"StackelbergSettings.probe_delays must be positive "
                                     f"integers, got {value!r}")
            elif isinstance(value, bool):
                continue
            elif isinstance(value, int):
                low = 0 if f.name in ("adjacent_tries", "cold_kink_walks") else 1
                if value < low:
                    raise ValueError(f"StackelbergSettings.{f.name} must be at least {low}, "
                                     f"got {value!r}")
            elif not (value > 0 and value < float("inf")):
                raise ValueError(f"StackelbergSettings.{f.name} must be positive and finite, "
                                 f"got {value!r}")
