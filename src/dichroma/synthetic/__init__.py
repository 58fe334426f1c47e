"""Data with a known answer (SPEC §7): measurements drawn from the models, simulated raw
captures of built-in objects, and the dissertation's experiments."""
