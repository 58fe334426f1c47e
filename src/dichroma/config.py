"""Process-wide settings: which kernels run (compiled or the NumPy reference)."""
