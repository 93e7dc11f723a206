"""The paper's own constants, where the robot, the experiments and the daemon read them:
the workspace pose force control starts from (Section IV-B, X0_ref), q0_ref computed
offline from it by closed-form IK, and the IV-B sequence (a joint move to q0_ref, then
force control on x with y and φ held)."""

from __future__ import annotations

from hpfc_base.kinematics import PlanarArm3, Vec3
from hpfc_hil.config import RobotConfig
from hpfc_hil.control import References, RefMode
from hpfc_hil.loop.trace import Phase

#: X0_ref of Section IV-B [m, m, rad]
X0_REF: Vec3 = (0.45, 0.0, 0.0)


def q0_reference(robot: RobotConfig, elbow: str, X0: Vec3 = X0_REF) -> Vec3:
    """q0_ref computed offline (Section IV-B) by closed-form planar IK."""
    return PlanarArm3.from_lengths(robot.links.lengths).ik_closed_form(X0, elbow)


def standard_phases(q0_ref: Vec3, fx_ref: float, t_position: float, t_force: float) -> list[Phase]:
    """Joint move to q0_ref, then force control on x with y = 0, φ = 0 held."""
    return [
        Phase(t_position, References(RefMode.JOINT, q=q0_ref)),
        Phase(t_force, References(RefMode.FORCE, X=(X0_REF[0], X0_REF[1], X0_REF[2]), fx=fx_ref)),
    ]
