"""Optimisation: residual functions, robust losses and a batched Gauss–Newton / LM solver."""

from objmap.optim.linearization import Linearization, retract
from objmap.optim.problem import ResidualBlock
from objmap.optim.residuals import dx_point_to_plane, point_to_plane
from objmap.optim.robust import L2, Cauchy, Huber, RobustLoss, huber_cost, huber_weight
from objmap.optim.solver import SolverInfo, SolverParams, SolverStatus, linearize, solve

__all__ = [
    "Cauchy",
    "Huber",
    "L2",
    "Linearization",
    "ResidualBlock",
    "RobustLoss",
    "SolverInfo",
    "SolverParams",
    "SolverStatus",
    "dx_point_to_plane",
    "huber_cost",
    "huber_weight",
    "linearize",
    "point_to_plane",
    "retract",
    "solve",
]
