"""The differentiable cost field: a continuous field over a map grid (bicubic C2 spline or
bilinear), evaluated identically in torch (batched), numpy / Drake AutoDiff and CasADi."""

from tnt_drake.costfield.autodiff import (
    Dual,
    autodiff_from_partials,
    chain_rule_autodiff,
    is_autodiff,
    split_autodiff,
)
from tnt_drake.costfield.field import CUBIC_BASIS, INTERP_MODES, LINEAR_BASIS, GridField, Interp

__all__ = [
    "GridField",
    "Interp",
    "INTERP_MODES",
    "CUBIC_BASIS",
    "LINEAR_BASIS",
    "Dual",
    "chain_rule_autodiff",
    "autodiff_from_partials",
    "is_autodiff",
    "split_autodiff",
]
