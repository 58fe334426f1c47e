"""Full-curve fits beyond the dissertation (SPEC §10): the public fronts, the
nonlinear and censored fits, their likelihood, solver and Cramér–Rao bounds."""

from .api import DEFAULT_METHOD, METHODS, MODELS, FitResult, fit

__all__ = ["DEFAULT_METHOD", "METHODS", "MODELS", "FitResult", "fit"]
