"""Compiled (Numba) twins of the hot paths; each module names its NumPy reference."""
