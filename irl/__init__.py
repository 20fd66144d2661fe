"""Human-cost learning: demonstrations, the max-entropy likelihood, fitting, validation."""

from .demos import EventSamples, WindowSet, cut_windows, windows_from_events
from .fit import FitOptions, FitResult, estimate_tau_h, fit_weights, mean_log_likelihood
from .human_model import (
    CrossValidation,
    HumanFit,
    HumanFitOptions,
    cross_validate,
    estimate_ds,
    estimate_tau,
    fit_human,
    validate_human,
)
from .likelihood import (
    DEFAULT_ABS_SMOOTHING_M,
    FeatureDerivatives,
    feature_derivatives,
    log_likelihood_and_grad,
    window_log_likelihood,
)
from .refine import RefineOptions, RefineResult, refine_human
from .synthetic import closed_loop_demonstrations, optimal_inputs, sample_demonstrations
from .validate import (
    ErrorFigures,
    IDMCalibration,
    ReplayOptions,
    ValidationReport,
    calibrate_idm,
    error_figures,
    replay_human,
    simulate_idm,
    validate,
)

__all__ = [
    "DEFAULT_ABS_SMOOTHING_M", "ErrorFigures", "EventSamples", "FeatureDerivatives", "FitOptions",
    "FitResult", "IDMCalibration", "ValidationReport", "WindowSet", "calibrate_idm", "cut_windows",
    "error_figures", "estimate_tau_h", "feature_derivatives", "fit_weights",
    "log_likelihood_and_grad", "mean_log_likelihood", "optimal_inputs", "replay_human",
    "sample_demonstrations", "simulate_idm", "validate", "window_log_likelihood",
    "windows_from_events", "CrossValidation", "HumanFit", "HumanFitOptions", "RefineOptions",
    "RefineResult", "ReplayOptions", "closed_loop_demonstrations", "cross_validate",
    "estimate_ds", "estimate_tau", "fit_human", "refine_human", "validate_human",
]
