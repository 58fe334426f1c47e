"""Per-curve outcome codes shared by every estimator: one table of code, name and
meaning, used by the kernels, the parameters file, the report, the CLI and the README."""

from enum import IntEnum


class FitStatus(IntEnum):
    """Why a curve's parameters are (or are not) trustworthy.

    Kernels never raise for a single bad curve: they return NaN parameters and
    one of these codes, and the rest of the batch goes on. :attr:`meaning` says
    what each code means in words (:data:`MEANINGS`).
    """

    OK = 0
    NOT_CONVERGED = 1
    ALL_SATURATED = 2
    NO_DIFFUSE = 3
    NO_SPECULAR = 4
    TOO_FEW_SAMPLES = 5
    NONNEGATIVE_SLOPE = 6
    INVALID_INPUT = 7
    NO_LIT_SAMPLES = 8
    POOR_FIT = 9
    AT_BOUND = 10
    NOT_IDENTIFIABLE = 11

    @property
    def meaning(self) -> str:
        """What the code means, in words."""
        return MEANINGS[self]

    @classmethod
    def describe(cls) -> str:
        """One line per code, ``"0: OK; 1: NOT_CONVERGED; ..."``, for file attributes."""
        return "; ".join(f"{s.value}: {s.name}" for s in cls)


#: The meaning of each code (SPEC §4.5, §5.4, §11).
MEANINGS = {
    FitStatus.OK: "fitted",
    FitStatus.NOT_CONVERGED: "the separation or the solver stopped at max_iter; the last estimate is kept",
    FitStatus.ALL_SATURATED: "every lit sample is saturated: nothing to fit the diffuse part on",
    FitStatus.NO_DIFFUSE: "no sample qualifies as a diffuse candidate (below the separation's threshold)",
    FitStatus.NO_SPECULAR: "no highlight above the diffuse part (a matte point), or a fitted lobe that vanished "
    "into its lower bound",
    FitStatus.TOO_FEW_SAMPLES: "fewer than 3 usable samples in the highlight, or no more samples than parameters",
    FitStatus.NONNEGATIVE_SLOPE: "the highlight does not fall off away from the mirror direction",
    FitStatus.INVALID_INPUT: (
        "the curve holds NaN or infinite values, or values beyond ±1e30: it is not fitted, the others are as without it"
    ),
    FitStatus.NO_LIT_SAMPLES: "no light position lights the point (every θi beyond ±90°)",
    FitStatus.POOR_FIT: "the model does not fit: chi2 beyond the 0.999 quantile of its dof with the noise given; "
    "the estimates are kept",
    FitStatus.AT_BOUND: "an estimate ended on a bound of the solver (Rd = 0, Rs or n at its ceiling, the tilt at its "
    "reach); its value is kept",
    FitStatus.NOT_IDENTIFIABLE: "the profile interval of n (or Rs) reaches an end of its allowed range: the data "
    "do not bound it; the value is kept (full-curve fits; li2007's `--fresnel estimate` keeps its status and shows "
    "this by an interval that reaches 1.3 or 2.0)",
}

#: The reflection models of the fits and the code of each in a parameters file (``model``
#: per point, SPEC §11); −1 where a point has no fit. Kept here, beside the statuses, so
#: that the checks of a file can read it.
MODEL_CODES = {"lambert": 0, "torrance-sparrow": 1, "microfacet": 2, "ggx": 3, "coloured": 4, "two-lobe": 5}
