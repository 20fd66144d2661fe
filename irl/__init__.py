"""Human-cost learning: demonstrations, the max-entropy likelihood, fitting, validation."""
