"""Full-curve fits beyond the dissertation (SPEC §10): the public fronts, the
nonlinear and censored fits, their likelihood, solver and Cramér–Rao bounds."""
