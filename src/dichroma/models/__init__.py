"""The physics, one function per equation (SPEC §1–2): geometry of the scan, the
reflection models, their lobes and the primitives over curves they share."""

from .reflection import (
    beckmann,
    beckmann_tan,
    dichromatic,
    fresnel,
    fresnel_cos,
    lambert,
    microfacet,
    smith_g1,
    smith_g1_tan,
    torrance_sparrow,
)

__all__ = [
    "beckmann",
    "beckmann_tan",
    "dichromatic",
    "fresnel",
    "fresnel_cos",
    "lambert",
    "microfacet",
    "smith_g1",
    "smith_g1_tan",
    "torrance_sparrow",
]
