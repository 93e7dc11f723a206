"""One case of ``tools/contact_stiffness_sweep.py``: a force loop against one contact, on
the PyBullet emulator's plant without the bus.

A module of the package (not of the tool) so that an
:class:`~hpfc_hil.experiments.engine.Engine`'s workers — local processes or a Dask
cluster's — can import :func:`run_case`; its arguments (configs, plant options, numbers)
pickle, and it builds its own seeded plant, so where it runs changes nothing.

What the bus would add is applied here: one cycle of torque delay (the drive latches the
RPDO at the next SYNC) and the encoders' quantisation (``counts_per_rad``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hpfc_hil.config import ControllerConfig, RobotConfig
from hpfc_hil.control import Measurement, References, RefMode, make_controller
from hpfc_hil.experiments.metrics import CONTACT_THRESHOLD_N, contact_losses
from hpfc_hil.paper import X0_REF
from sim_bus.pybullet_arm import PybulletArmPlant, PybulletOptions

#: (table label, controller, force law) of each controller the sweep runs; the law is
#: None for a controller without one
CONTROLLERS: tuple[tuple[str, str, str | None], ...] = (
    ("proposed adaptive K_f + reflex", "proposed", "adaptive"),
    ("proposed K_f = 10 F^ref", "proposed", "constant"),
    ("hpfc", "hpfc", None),
    ("drac", "drac", None),
)

#: the band the low-passed force settles into (a share of F_x^ref); a contact loss is
#: what hpfc_hil.experiments.metrics counts: the raw force below CONTACT_THRESHOLD_N for
#: LOSS_MIN_CYCLES or more after the first touch
BAND_SHARE = 0.05
LOSS_MIN_CYCLES = 20
#: the band is judged from this long after the touch [s] (the issue's "within ±5 % from
#: 5 s after the touch")
BAND_FROM_TOUCH = 5.0


@dataclass(frozen=True)
class Outcome:
    """What one case measured."""

    peak: float  #: raw [N]
    losses: int  #: contact losses after the first touch (as metrics.py counts them)
    settle: float  #: [s] from force on; nan: never within ±5 % to the end
    mean: float  #: low-passed force, last second [N]
    sigma: float  #: [N]
    touch: float  #: first touch [s] from force on; nan: none
    #: the low-passed force stayed within ±5 % of F_x^ref from 5 s after the touch to the
    #: end (False too when the run ends sooner or never touches)
    in_band: bool = False


def approach_distance(opts: PybulletOptions) -> float:
    """How far the tip travels from X0_ref to the mount's face [m] (the face at
    ``mount_x``, less the tip's radius)."""
    if opts.mount_x is None:
        raise ValueError("mount_x = None; accepted: a mount face in front of X0_ref (a number)")
    return opts.mount_x - X0_REF[0] - opts.tip_radius


def run_case(
    robot: RobotConfig,
    cfg: ControllerConfig,
    name: str,
    law: str | None,
    opts: PybulletOptions,
    fx: float,
    seconds: float,
    counts_per_rad: Sequence[float],
) -> Outcome:
    """Force control of F_x^ref = ``fx`` for ``seconds`` with controller ``name`` (force
    law ``law``, or controller.yaml's for None) from rest at ``opts.reference_pose``,
    against the plant of ``opts``; the encoders quantised to ``counts_per_rad``."""
    if law is not None:
        cfg = cfg.with_force(law=law)
    q0 = opts.reference_pose
    plant = PybulletArmPlant(robot, opts)
    try:
        plant.reset(q0)
        ctrl = make_controller(name, robot, cfg, "5N" if fx > 3 else "2N")
        ctrl.reset(q0)
        refs = References(RefMode.FORCE, X=X0_REF, fx=fx)
        n = round(seconds / robot.sample_time)
        force, filt = np.empty(n), np.empty(n)
        tau = (0.0, 0.0, 0.0)
        for k in range(n):
            q = tuple(round(v * c) / c for v, c in zip(plant.joint_angles(), counts_per_rad, strict=True))
            cmd = ctrl.update(Measurement(q, plant.load_cell()), refs)  # type: ignore[arg-type]
            plant.step(tau)  # the torque latched at this SYNC is last cycle's
            tau = cmd.tau
            force[k] = plant.contact_force
            filt[k] = cmd.internals.force_filtered
    finally:
        plant.close()
    return outcome(force, filt, fx, robot.sample_time)


def outcome(force: np.ndarray, filt: np.ndarray, fx: float, Ts: float) -> Outcome:
    """The measures of a run's contact force and low-passed force (one sample per cycle
    of ``Ts``)."""
    n = len(force)
    on = force > CONTACT_THRESHOLD_N
    first = int(np.argmax(on)) if on.any() else -1
    losses = contact_losses(force, CONTACT_THRESHOLD_N, LOSS_MIN_CYCLES)
    off_band = np.abs(filt - fx) > BAND_SHARE * fx
    judged = first + round(BAND_FROM_TOUCH / Ts)
    in_band = bool(first >= 0 and judged < n and not off_band[judged:].any())
    outside = np.flatnonzero(off_band)
    settle = (
        math.nan if outside.size and outside[-1] >= n - 1 else (outside[-1] + 1) * Ts if outside.size else 0.0
    )
    last = filt[-round(1.0 / Ts) :]
    return Outcome(
        float(force.max()),
        losses,
        settle,
        float(last.mean()),
        float(last.std()),
        first * Ts if first >= 0 else math.nan,
        in_band,
    )


def table_row(joints: str, k: float, c: float, fx: float, label: str, o: Outcome) -> str:
    """The sweep's Markdown table row of one case."""
    return (
        f"| {joints} | {k:.0e} | {c:g} | {fx:g} | {label} | {o.touch:.2f} | {o.peak:.1f} "
        f"| {o.losses} | {'yes' if o.in_band else 'no'} | {o.settle:.2f} | {o.mean:.2f} | {o.sigma:.3f} |"
    )
