"""The control core: the blocks of the paper's Fig. 2 and the two baselines.

| block (Fig. 2)                         | module                  | equations |
|----------------------------------------|-------------------------|-----------|
| identity disturbance observer          | ``idob``                | (4)-(11)  |
| force low-pass, implicit force law     | ``force_law``           | (13)-(15) |
| inverse kinematics                     | ``inverse_kinematics``  | (16)-(21) |
| PFC with torque constraint             | ``pfc``                 | (22)-(40) |
| acceleration control + saturation      | ``base``, ``saturation``| (35)      |
| the proposed controller (composition)  | ``proposed``            | Fig. 2    |
| conventional HPFC                      | ``hpfc``                | (41)-(44) |
| DRAC                                   | ``drac``                | (45)-(46) |

``inertia_margin`` is no block of Fig. 2: the linearised joint loop (IDOB + PFC) on an
arm whose inertia differs from J_n, for commissioning (how far below J_n the arm may be).
"""

from __future__ import annotations

from hpfc_hil.config import ControllerConfig, RobotConfig
from hpfc_hil.control.base import Controller
from hpfc_hil.control.drac import DracController
from hpfc_hil.control.hpfc import HpfcController
from hpfc_hil.control.proposed import ProposedController
from hpfc_hil.control.types import Command, ControlInternals, Measurement, References, RefMode

CONTROLLER_NAMES = ("proposed", "hpfc", "drac")


def make_controller(name: str, robot: RobotConfig, cfg: ControllerConfig, gain_set: str = "2N") -> Controller:
    """Build a controller by name; ``gain_set`` picks the baselines' gains ("2N", "5N")."""
    if name == "proposed":
        return ProposedController(robot, cfg)
    if name == "hpfc":
        sets = cfg.hpfc.gain_sets
        if gain_set not in sets:
            raise ValueError(f"gain_set = {gain_set!r}; accepted for hpfc: {', '.join(sets)}")
        return HpfcController(robot, cfg, sets[gain_set])
    if name == "drac":
        sets = cfg.drac.gain_sets
        if gain_set not in sets:
            raise ValueError(f"gain_set = {gain_set!r}; accepted for drac: {', '.join(sets)}")
        return DracController(robot, cfg, sets[gain_set])
    raise ValueError(f"controller = {name!r}; accepted: {', '.join(CONTROLLER_NAMES)}")


__all__ = [
    "CONTROLLER_NAMES",
    "Command",
    "ControlInternals",
    "Controller",
    "DracController",
    "HpfcController",
    "Measurement",
    "ProposedController",
    "RefMode",
    "References",
    "make_controller",
]
