"""PyBullet model of the arm, the steel mount and the load cell: the emulator's plant.

Built from ``config/robot.yaml`` (a URDF is generated from it):

* three links along x, revolute about z, in the horizontal plane (no gravity load on the
  joints); link i carries its rod (m1, m3, m5, uniform) and the motor at its far end
  (m2 on link 1, m4 on link 2);
* reflected rotor inertia: PyBullet has no armature field, so each joint gets a
  collision-free disc of inertia J_r N² mounted on the *fixed base*, co-axial with the
  world z axis, and tied to its joint by a ``JOINT_GEAR`` constraint of ratio 1, so that
  the disc spins at q̇_i and adds J_r N² to M_ii only (a disc on the moving parent link
  would also add its inertia to every joint below it). J_r N² is chosen as in the
  nominal plant: diag M(q_ref) = J_n (times ``inertia_scale``); coupling and pose
  dependence stay;
* ``joints: rigid``: the disc is tied to its joint by a ``JOINT_GEAR`` constraint (a
  rigid gear); ``joints: flexible``: the disc is the rotor of a two-mass flexible joint
  (:mod:`sim_bus.flexible_joints`): no constraint, the flexspline's spring and damper
  torque K (θ - q) + D (θ̇ - q̇) is applied to the link joint and its reaction to the
  disc at every physics step, the motor torque acts on the disc, and the encoder reads
  the disc (the motor side), not the link;
* harmonic-drive friction: Coulomb (stiction) through PyBullet's velocity motor with
  target 0 and maximum force f_c, viscous b q̇ applied with the torque; on the joint
  (rigid) or on the rotor (flexible: the wave generator is where a harmonic drive loses);
* the steel mount: a fixed box whose face is at x = ``mount_x``, 0.6 m deep, so that the
  tip (reach 0.6 m) cannot come out of its back at any torque; the tip is a small
  sphere; the load cell's compliance in series with the mount is PyBullet's soft
  contact (``contactStiffness``, ``contactDamping``, solved implicitly by the engine);
  the load cell reads the contact normal force along the end-effector axis, plus
  Gaussian noise (seeded), rounded to ``force_resolution``;
* ``substeps`` physics steps per control period, at least enough for
  ``steps_per_period`` steps per period of the highest resonance
  (:func:`~sim_bus.flexible_joints.modal_frequencies` at the reference pose, gear springs
  and contact spring included);
* the mount is put in place at ``mount_from`` [s] or later, as soon as no part of the arm
  is where it goes (the stretched start pose lies through it).
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as pb

from hpfc_base.kinematics import PlanarArm3, Vec3
from hpfc_base.robot import RobotConfig
from sim_bus.flexible_joints import gear_damping, modal_frequencies, natural_frequencies, substeps_for
from sim_bus.rigid_arm import reflected_inertia, rigid_body_mass_matrix

_NOISE_BLOCK = 1024  #: load-cell noise values drawn at a time


@dataclass(frozen=True)
class Push:
    """An external force on a link (IV-C: the experimenter's hand), in the world frame,
    at ``at`` × the link length from the link's joint; trapezoidal in time."""

    link: int  #: 1, 2 or 3
    start: float  #: [s]
    stop: float  #: [s]
    force: tuple[float, float]  #: (F_x, F_y) at full strength [N]
    at: float = 1.0  #: position along the link, 0 = its joint, 1 = its far end
    ramp: float = 0.2  #: rise and fall time [s]
    #: "world": ``force`` in the world frame; "link": (along the link, perpendicular to it,
    #: counter-clockwise positive), turning with the link as a hand pushing on it would
    frame: str = "world"

    def scale(self, t: float) -> float:
        if t < self.start or t > self.stop:
            return 0.0
        if self.ramp <= 0:
            return 1.0
        return min(1.0, (t - self.start) / self.ramp, (self.stop - t) / self.ramp)


@dataclass(frozen=True)
class PybulletOptions:
    inertia_scale: float = 1.0
    reference_pose: Vec3 = (0.0, 0.0, 0.0)
    viscous: Vec3 = (0.5, 0.4, 0.2)  #: [N m s/rad]
    coulomb: Vec3 = (0.3, 0.25, 0.15)  #: [N m]
    mount_x: float | None = 0.48  #: face of the mount [m]; None: no mount
    mount_from: float = 0.0  #: [s]
    contact_stiffness: float = 1e3  #: load cell + mount in series [N/m]
    contact_damping: float = 50.0  #: [N s/m]
    force_noise: float = 0.01  #: load-cell noise std [N] (seeded)
    force_resolution: float = 0.0  #: load-cell resolution [N]; 0: not rounded
    tip_radius: float = 0.005  #: [m]
    substeps: int = 1  #: physics steps per control period (at least)
    #: > 0: more substeps if the highest resonance would get fewer steps per period
    steps_per_period: int = 0
    seed: int = 0
    pushes: tuple[Push, ...] = ()
    joints: str = "rigid"  #: "rigid" (gear constraint) or "flexible" (two-mass)
    gear_stiffness: Vec3 = (1.4e4, 1.1e4, 0.6e4)  #: flexspline K [N m/rad] (flexible)
    gear_damping_ratio: float = 0.05  #: ζ of each joint's two-mass mode (flexible)


def _link(
    name: str, mass: float, com: float, izz: float, length: float, radius: float, tip: float = 0.0
) -> str:
    coll = ""
    if tip:
        coll = (
            f'<collision><origin xyz="{length} 0 0"/>'
            f'<geometry><sphere radius="{tip}"/></geometry></collision>'
        )
    ixx = 0.5 * mass * radius * radius
    return (
        f'<link name="{name}"><inertial><origin xyz="{com} 0 0"/><mass value="{mass}"/>'
        f'<inertia ixx="{ixx}" iyy="{izz}" izz="{izz}" ixy="0" ixz="0" iyz="0"/></inertial>{coll}</link>'
    )


def _disc(name: str, izz: float) -> str:
    return (
        f'<link name="{name}"><inertial><origin xyz="0 0 0"/><mass value="0.1"/>'
        f'<inertia ixx="{izz / 2}" iyy="{izz / 2}" izz="{izz}" ixy="0" ixz="0" iyz="0"/></inertial></link>'
    )


def _joint(name: str, parent: str, child: str, x: float, z: float = 0.0) -> str:
    return (
        f'<joint name="{name}" type="continuous"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{x} 0 {z}"/><axis xyz="0 0 1"/><dynamics damping="0" friction="0"/></joint>'
    )


def arm_urdf(robot: RobotConfig, rotor: tuple[float, float, float], tip_radius: float) -> str:
    lengths = robot.links.lengths
    rods = robot.links.masses
    motors = (*robot.links.motor_masses, 0.0)
    parts = ['<?xml version="1.0"?><robot name="hpfc_arm">']
    parts.append(
        '<link name="base"><inertial><mass value="0"/>'
        '<inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/></inertial></link>'
    )
    for i in range(3):
        ll, mr, mm = lengths[i], rods[i], motors[i]
        m = mr + mm
        c = (mr * ll / 2 + mm * ll) / m
        izz = mr * ll * ll / 12 + mr * (ll / 2 - c) ** 2 + mm * (ll - c) ** 2
        parts.append(_link(f"link{i + 1}", m, c, izz, ll, 0.01, tip_radius if i == 2 else 0.0))
        parts.append(
            _joint(
                f"q{i + 1}",
                "base" if i == 0 else f"link{i}",
                f"link{i + 1}",
                0.0 if i == 0 else lengths[i - 1],
            )
        )
    for i in range(3):
        parts.append(_disc(f"rotor{i + 1}", rotor[i]))
        parts.append(_joint(f"rotor{i + 1}", "base", f"rotor{i + 1}", 0.0, -0.05 * (i + 1)))
    parts.append("</robot>")
    return "".join(parts)


class PybulletArmPlant:
    """The emulator's plant: ``step(tau)``, ``joint_angles()``, ``load_cell()``."""

    def __init__(self, robot: RobotConfig, options: PybulletOptions | None = None):
        self.opt = o = options or PybulletOptions()
        if o.joints not in ("rigid", "flexible"):
            raise ValueError(f"joints = {o.joints!r}; accepted: 'rigid' or 'flexible'")
        self.flexible = o.joints == "flexible"
        self.Ts = robot.sample_time
        self.arm = PlanarArm3.from_lengths(robot.links.lengths)
        self.arm_lengths = tuple(robot.links.lengths)
        self.rotor = reflected_inertia(robot, o.reference_pose, o.inertia_scale)
        link_diag = np.diag(rigid_body_mass_matrix(robot, o.reference_pose))
        self.gear_damping: Vec3 = (
            gear_damping(o.gear_stiffness, self.rotor, tuple(link_diag), o.gear_damping_ratio)  # type: ignore[arg-type]
            if self.flexible
            else (0.0, 0.0, 0.0)
        )
        #: undamped natural frequencies at the reference pose, contact included [Hz]
        self.frequencies = self._frequencies(robot)
        self.substeps = max(
            o.substeps,
            substeps_for(float(self.frequencies[-1]), self.Ts, o.steps_per_period)
            if o.steps_per_period
            else 1,
        )
        self.client = pb.connect(pb.DIRECT)
        c = self.client
        pb.setGravity(0, 0, 0, physicsClientId=c)
        pb.setTimeStep(self.Ts / self.substeps, physicsClientId=c)
        pb.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=c)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "arm.urdf"
            path.write_text(arm_urdf(robot, self.rotor, o.tip_radius))
            self.body = pb.loadURDF(
                str(path), useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c
            )
        self.joints = (0, 1, 2)
        self.discs = (3, 4, 5)
        self._all = (*self.joints, *self.discs)
        for j in self._all:
            pb.changeDynamics(
                self.body, j, linearDamping=0, angularDamping=0, jointDamping=0, physicsClientId=c
            )
            pb.setJointMotorControl2(
                self.body, j, pb.VELOCITY_CONTROL, targetVelocity=0, force=0, physicsClientId=c
            )
        if not self.flexible:
            for j, d in zip(self.joints, self.discs, strict=True):
                cid = pb.createConstraint(
                    self.body,
                    j,
                    self.body,
                    d,
                    pb.JOINT_GEAR,
                    (0, 0, 1),
                    (0, 0, 0),
                    (0, 0, 0),
                    physicsClientId=c,
                )
                pb.changeConstraint(cid, gearRatio=-1, maxForce=1e6, erp=0.8, physicsClientId=c)
        self._friction = tuple(o.coulomb)
        self._friction_joints = self.discs if self.flexible else self.joints
        for j, fc in zip(self._friction_joints, self._friction, strict=True):
            pb.setJointMotorControl2(
                self.body, j, pb.VELOCITY_CONTROL, targetVelocity=0, force=fc, physicsClientId=c
            )
        self.mount = None
        self._rng = np.random.default_rng(o.seed)
        self._noise_left: list[float] = []  # load-cell noise drawn and not used yet, last first
        self.t = 0.0
        self.contact_force = 0.0
        self._read_state()

    def _frequencies(self, robot: RobotConfig) -> np.ndarray:
        """The resonances the physics step must resolve: the six-mass model (flexible) or
        the rigid arm on the contact spring, at the reference pose."""
        o = self.opt
        q = o.reference_pose
        _, J = self.arm.fk_jacobian(q)
        jx = (J[0][0], J[0][1], J[0][2])
        k_c = o.contact_stiffness if o.mount_x is not None else 0.0
        links = rigid_body_mass_matrix(robot, q)
        if self.flexible:
            return modal_frequencies(self.rotor, links, o.gear_stiffness, k_c, jx)
        return natural_frequencies(links + np.diag(self.rotor), k_c * np.outer(jx, jx))

    def _place_mount(self) -> None:
        o, c = self.opt, self.client
        # a steel block 60 cm deep, 1 m wide and 1 m high: the tip (reach 0.6 m from the
        # base) cannot get beyond 0.3 m into it, nearer to any other face than to the front
        # one, so however far a soft contact lets it in, the contact normal stays the front
        # face's and the tip cannot come out behind or beside
        half = (0.3, 0.5, 0.5)
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
        self.mount = pb.createMultiBody(0, shape, basePosition=(o.mount_x + half[0], 0, 0), physicsClientId=c)
        pb.changeDynamics(
            self.body,
            2,
            contactStiffness=o.contact_stiffness,
            contactDamping=o.contact_damping,
            lateralFriction=0.0,
            physicsClientId=c,
        )

    def _clear_of_mount(self) -> bool:
        """The mount is only put in place once no part of the arm is where it goes (an
        operator installs it after the arm has moved out of the way)."""
        x_max = self.opt.mount_x - self.opt.tip_radius - 1e-3  # type: ignore[operator]
        th, x = 0.0, 0.0
        for q, length in zip(self._q, self.arm_lengths, strict=True):
            th += q
            x += length * math.cos(th)
            if x >= x_max:
                return False
        return True

    def reset(self, q: Vec3, dq: Vec3 = (0.0, 0.0, 0.0)) -> None:
        for j, d, qi, vi in zip(self.joints, self.discs, q, dq, strict=True):
            pb.resetJointState(self.body, j, qi, vi, physicsClientId=self.client)
            pb.resetJointState(self.body, d, qi, vi, physicsClientId=self.client)
        self.t = 0.0
        self._read_state()

    def _read_state(self) -> None:
        s0, s1, s2, s3, s4, s5 = pb.getJointStates(self.body, self._all, self.client)
        self._q = (s0[0], s1[0], s2[0])
        self._dq = (s0[1], s1[1], s2[1])
        self._th = (s3[0], s4[0], s5[0])
        self._dth = (s3[1], s4[1], s5[1])
        self._rotors_read = True

    def _read_links(self) -> None:
        """The links' state alone, for a rigid arm's step (nothing in it needs the rotors):
        the rotors are read when asked for (:meth:`rotor_state`), from the same state."""
        s0, s1, s2 = pb.getJointStates(self.body, self.joints, self.client)
        self._q = (s0[0], s1[0], s2[0])
        self._dq = (s0[1], s1[1], s2[1])
        self._rotors_read = False

    def joint_state(self) -> tuple[Vec3, Vec3]:
        """The links' angles and rates (the truth, not what an encoder sees)."""
        return self._q, self._dq

    def rotor_state(self) -> tuple[Vec3, Vec3]:
        """The rotors' angles and rates in joint units (θ, θ̇; equal to the links' when
        the joints are rigid)."""
        if not self._rotors_read:
            self._read_state()
        return self._th, self._dth

    def joint_angles(self) -> Vec3:
        """What the motor encoders measure: the rotor angle / gear ratio (the link angle
        when the joints are rigid)."""
        return self._th if self.flexible else self._q

    def gear_torque(self) -> Vec3:
        """The torque the flexspline passes to the link, K (θ - q) + D (θ̇ - q̇) [N m]
        (flexible), or zeros (rigid)."""
        if not self.flexible:
            return (0.0, 0.0, 0.0)
        K, D = self.opt.gear_stiffness, self.gear_damping
        q, dq, th, dth = self._q, self._dq, self._th, self._dth
        return tuple(K[i] * (th[i] - q[i]) + D[i] * (dth[i] - dq[i]) for i in range(3))  # type: ignore[return-value]

    def step(self, tau: Vec3) -> None:
        o, c = self.opt, self.client
        if (
            self.mount is None
            and o.mount_x is not None
            and self.t >= o.mount_from - 1e-12
            and self._clear_of_mount()
        ):
            self._place_mount()
        b0, b1, b2 = o.viscous
        t0, t1, t2 = tau[0], tau[1], tau[2]
        pushes = o.pushes
        body, step_simulation, torque = self.body, pb.stepSimulation, pb.TORQUE_CONTROL
        set_torques = pb.setJointMotorControlArray
        if self.flexible:
            # the flexspline's torque K (θ - q) + D (θ̇ - q̇) on the link, its reaction and the
            # motor torque (less the viscous friction b θ̇) on the rotor, at every step
            k0, k1, k2 = o.gear_stiffness
            d0, d1, d2 = self.gear_damping
            joints = self._all
            for _ in range(self.substeps):
                if pushes:
                    self._apply_pushes()
                q, dq, th, dth = self._q, self._dq, self._th, self._dth
                g0 = k0 * (th[0] - q[0]) + d0 * (dth[0] - dq[0])
                g1 = k1 * (th[1] - q[1]) + d1 * (dth[1] - dq[1])
                g2 = k2 * (th[2] - q[2]) + d2 * (dth[2] - dq[2])
                forces = [g0, g1, g2, t0 - g0 - b0 * dth[0], t1 - g1 - b1 * dth[1], t2 - g2 - b2 * dth[2]]
                set_torques(body, joints, torque, forces=forces, physicsClientId=c)
                step_simulation(c)
                self._read_state()
        else:
            joints = self.joints
            for _ in range(self.substeps):
                if pushes:
                    self._apply_pushes()
                dq = self._dq
                forces = [t0 - b0 * dq[0], t1 - b1 * dq[1], t2 - b2 * dq[2]]
                set_torques(body, joints, torque, forces=forces, physicsClientId=c)
                step_simulation(c)
                self._read_links()
        self.t += self.Ts
        self.contact_force = self._contact_force()

    def _apply_pushes(self) -> None:
        """External forces are cleared by every stepSimulation: apply them each step."""
        for p in self.opt.pushes:
            s = p.scale(self.t)
            if s == 0.0:
                continue
            pos, orn = pb.getLinkState(self.body, p.link - 1, physicsClientId=self.client)[4:6]
            along = pb.multiplyTransforms(
                pos, orn, (p.at * self.arm_lengths[p.link - 1], 0, 0), (0, 0, 0, 1)
            )[0]
            fx, fy = p.force
            if p.frame == "link":
                th = sum(self._q[: p.link])
                c, sn = math.cos(th), math.sin(th)
                fx, fy = c * p.force[0] - sn * p.force[1], sn * p.force[0] + c * p.force[1]
            force = (s * fx, s * fy, 0.0)
            pb.applyExternalForce(
                self.body, p.link - 1, force, along, pb.WORLD_FRAME, physicsClientId=self.client
            )

    def _contact_force(self) -> float:
        if self.mount is None:
            return 0.0
        pts = pb.getContactPoints(self.body, self.mount, linkIndexA=2, physicsClientId=self.client)
        phi = self._q[0] + self._q[1] + self._q[2]
        axis = (math.cos(phi), math.sin(phi))
        # contactNormalOnB points from the mount toward the arm; the cell is compressed
        # when the mount pushes the tip back along -axis
        return sum(p[9] * -(p[7][0] * axis[0] + p[7][1] * axis[1]) for p in pts)

    def load_cell(self) -> float:
        """What the cell reads [N]: the contact force along its axis, plus noise, rounded
        to its resolution."""
        f = self.contact_force
        o = self.opt
        if o.force_noise > 0:
            f += self._noise()
        r = o.force_resolution
        return round(f / r) * r if r > 0 else f

    def _noise(self) -> float:
        """The next draw of N(0, force_noise²) from the seeded generator. Drawn a block at
        a time: the generator gives the same sequence in blocks as one by one (each draw
        takes the same bits in turn), and a draw of one costs as much as a block of many."""
        if not self._noise_left:
            self._noise_left = self._rng.normal(0.0, self.opt.force_noise, _NOISE_BLOCK).tolist()
            self._noise_left.reverse()  # taken from the end
        return self._noise_left.pop()

    def mass_matrix(self, q: Vec3) -> np.ndarray:
        """The joint-space mass matrix the emulated arm has at low frequency: PyBullet's
        6-DoF matrix (arm + rotor discs) reduced through the gear (disc rate = joint rate;
        for flexible joints the rigid-gear limit)."""
        full = np.array(pb.calculateMassMatrix(self.body, [*q, *q], physicsClientId=self.client))
        T = np.vstack([np.eye(3), np.eye(3)])
        return T.T @ full @ T

    def close(self) -> None:
        pb.disconnect(self.client)
