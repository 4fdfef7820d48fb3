"""Centroidal quadruped model (DESIGN §1)."""

from vnqp.dynamics.centroidal import (
    GRAVITY,
    NU,
    NX,
    CentroidalParams,
    centroidal_dynamics,
    linearize,
    skew,
    velocity_input_matrix,
)

__all__ = [
    "GRAVITY",
    "NX",
    "NU",
    "CentroidalParams",
    "centroidal_dynamics",
    "linearize",
    "skew",
    "velocity_input_matrix",
]
