"""Insertion constraints: the paper's material point F_r (eq. 6-15) and the sliding point of
the link that sits in the opening."""

from cjik.constraints.insertion import InsertionConstraint, selection_matrix
from cjik.constraints.opening import OpeningConstraint

__all__ = ["InsertionConstraint", "OpeningConstraint", "selection_matrix"]
