"""The dissertation's method in NumPy, the reference (SPEC §4–6): the separation, the
log-linear specular fit and the grid over the refractive index."""
