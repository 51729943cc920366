"""Control: the RA-CBF safety filter (eq. 9) and its QP solvers."""

from racbf.control.filter import (
    MODES,
    ConstraintRows,
    FilterConfig,
    FilterResult,
    Neighbours,
    SafetyFilter,
    constraint_rows,
    scene_neighbours,
)
from racbf.control.qp import SOLVERS, QPSolution, solve_filter_qp

__all__ = [
    "MODES",
    "SOLVERS",
    "ConstraintRows",
    "FilterConfig",
    "FilterResult",
    "Neighbours",
    "QPSolution",
    "SafetyFilter",
    "constraint_rows",
    "scene_neighbours",
    "solve_filter_qp",
]
