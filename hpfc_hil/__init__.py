"""hpfc-hil: robust hybrid position/force control (IDOB + PFC + implicit force law +
Levenberg–Marquardt IK) of a planar 3-link arm, with the paper's two baselines."""

__version__ = "0.1.0"
