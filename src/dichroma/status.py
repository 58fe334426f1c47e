"""Per-curve outcome codes shared by every estimator."""

from enum import IntEnum


class FitStatus(IntEnum):
    """Why a curve's parameters are (or are not) trustworthy.

    Kernels never raise for a single bad curve: they return NaN parameters and
    one of these codes, and the rest of the batch goes on.
    """

    OK = 0
    #: The separation hit its iteration cap before ``tol`` was met (SPEC §4.5);
    #: the last estimate is still reported.
    NOT_CONVERGED = 1
    #: Every lit sample is flagged saturated.
    ALL_SATURATED = 2
    #: No sample qualifies as a diffuse candidate (SPEC §4.1).
    NO_DIFFUSE = 3
    #: The specular component has no positive peak (SPEC §5).
    NO_SPECULAR = 4
    #: Fewer than three usable samples in the specular lobe (SPEC §5.4).
    TOO_FEW_SAMPLES = 5
    #: The log-linear specular fit has a non-negative slope (SPEC §5.4).
    NONNEGATIVE_SLOPE = 6
    #: The curve holds NaN or infinite values.
    INVALID_INPUT = 7
    #: No sample is lit (every ``|θi| ≥ 90°``).
    NO_LIT_SAMPLES = 8

    @classmethod
    def describe(cls) -> str:
        """One line per code, ``"0: OK; 1: NOT_CONVERGED; ..."``, for file attributes."""
        return "; ".join(f"{s.value}: {s.name}" for s in cls)
