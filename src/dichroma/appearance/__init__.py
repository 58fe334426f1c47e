"""From parameters to what people look at (SPEC §8): colorimetry, relit pictures,
figures, the HTML report and the scores against a truth."""
