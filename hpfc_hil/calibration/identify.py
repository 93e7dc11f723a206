"""Identification of each joint's inertia about q0_ref and its friction (``hpfc identify``).

The commissioning step docs/method.md asks for: J_n must be identified, not guessed high
(:mod:`hpfc_hil.control.inertia_margin`: the loop is unstable once the arm's inertia is
below about 0.2 × J_n). docs/identify.md says how to run it.

**The excitation goes through the supervisor.** :func:`run_identification` drives a
:class:`~hpfc_hil.loop.control_loop.ControlLoop` whose supervisor is the daemon's own
:class:`~hpfc_hil.loop.supervisor.Supervisor`: it refuses to start unless the supervisor is
``idle``, not in fault, no stop latched and the torque limits set (:func:`refusal`); then
it sends ``position`` (the move to q0_ref), waits until settled, and per joint sends one
``excite`` request (joint, amplitude, band, duration), which the supervisor validates
(range, mode, limits) and turns, cycle by cycle, into a joint reference: q0_ref with that
joint offset by a faded chirp, the other joints held at q0_ref by the controller. Every
check of the supervisor stays armed meanwhile (workspace, torque saturation, a speed
limit, TPDOs, …); a stop or a fault ends the excitation at its cycle boundary and the run
with :class:`IdentifyAbortedError`. The same code runs in lockstep on the emulator and on real
deadlines on a bus (:mod:`hpfc_hil.cli.identify`).

**What is recorded.** Per cycle m: the encoder angles q(m) as read from the TPDOs
(``ArmReading.q``, not the observer's estimate) and the torque sent in the RPDO, u(m) =
the per-mille value × the drive's N m per mille (what the drive latches, after the
driver's rounding and its 0x6072 clamp).

**The model.** The drive latches the RPDO of cycle m - 1 at SYNC m and applies it until
SYNC m + 1 (one cycle of delay), so with v(m) = (q(m) - q(m-1)) / T_s and
a(m) = (q(m+1) - 2 q(m) + q(m-1)) / T_s² (the velocity and the acceleration of that
period, exact for a semi-implicit Euler plant such as the emulator's), joint i obeys

    u_i(m-1) = J_i a_i(m) + b_i v_i(m) + c_i sgn(v_i(m)) + Σ_{j≠i} M_ij a_j(m)

J_i = M_ii(q0_ref) (constant while the other joints are held: M_ii of a planar arm does
not depend on q_i, nor on q_1 … q_i; and the velocity-product terms of joint i's own rate
vanish, ∂M_ii/∂q_i = 0), b_i viscous, c_i Coulomb friction. The coupling terms
M_ij a_j (the held joints' small accelerations) are kept as regressors whose values are
not reported.

**The least squares.** Every column — a, v, sgn(v) and u(m-1) — is passed through the same
zero-phase FIR low-pass (a Hann window of ``2 L + 1`` taps, L = ``smoothing`` / T_s):
filtering both sides of a linear equation by the same filter keeps it exact, and takes
the encoder's quantisation out of a(m) without shifting anything in time. Rows are kept
where the excited joint's |v| stays above ``v_min`` over the whole filter window (away
from the reversals, where the joint may stick and sgn(v) is not the friction). Then θ =
[J_i, b_i, c_i, M_ij…] = argmin ‖X θ − y‖₂ (``numpy.linalg.lstsq``); the covariance is
σ² (XᵀX)⁻¹ with σ² = ‖r‖² / (N − p), multiplied by 1 / Σ h_k² (the filter's correlation
length: the residuals of neighbouring rows are not independent), and the standard error
of each value is the square root of its diagonal entry.

**The verdict.** J_i / J_n,i is compared with the band the loop tolerates: from
:func:`~hpfc_hil.control.inertia_margin.smallest_inertia_ratio` to
:func:`~hpfc_hil.control.inertia_margin.largest_inertia_ratio` (the same linearised joint
loop, on the controller's poles and T_ref: about 0.17-0.2 and 9); outside it, the
suggestion is to set J_n (``robot.yaml``, ``nominal_inertia``) to the identified value.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from hpfc_hil.config import ControllerConfig, RobotConfig
from hpfc_hil.control.inertia_margin import largest_inertia_ratio, smallest_inertia_ratio
from hpfc_hil.control.pfc import design_pfc
from hpfc_hil.errors import EXIT_ABORTED, EXIT_REFUSED
from hpfc_hil.loop.control_loop import ControlLoop, CycleResult
from hpfc_hil.loop.requests import Request, RequestKind
from hpfc_hil.loop.supervisor import (
    EXCITE_DURATION,
    EXCITE_MAX_AMPLITUDE,
    EXCITE_MAX_FREQUENCY,
    Mode,
)

log = logging.getLogger(__name__)

#: zero-torque cycles run before the checks, so that the supervisor has seen the bus (TPDOs,
#: drive faults, the tip's pose) before it is asked anything
OBSERVE_CYCLES = 20


class IdentifyError(Exception):
    """An identification that did not run or did not finish; ``code``: the exit code."""

    code = EXIT_REFUSED


class IdentifyRefusedError(IdentifyError):
    """Refused before anything moved (the state, or a request the supervisor refused)."""

    code = EXIT_REFUSED


class IdentifyAbortedError(IdentifyError):
    """Started and aborted: a stop, a fault, or a position that did not settle."""

    code = EXIT_ABORTED


@dataclass(frozen=True)
class ExcitationPlan:
    """What :func:`run_identification` sends: one ``excite`` per joint, in turn."""

    joints: tuple[int, ...] = (1, 2, 3)
    amplitude: float = 0.2  #: joint-reference amplitude A [rad]
    f_start: float = 0.2  #: chirp start [Hz]
    f_stop: float = 1.5  #: chirp end [Hz]
    seconds: float = 10.0  #: per joint [s]
    settle_timeout: float = 15.0  #: longest wait for the position to settle [s]
    smoothing: float = 0.025  #: L T_s: half-width of the zero-phase filter [s]

    def problems(self) -> list[str]:
        """What is out of range, one line each, naming the value and the accepted range."""
        out = []
        if not self.joints or any(j not in (1, 2, 3) for j in self.joints):
            out.append(f"joints = {list(self.joints)}; accepted: one or more of 1, 2, 3")
        elif len(set(self.joints)) != len(self.joints):
            out.append(f"joints = {list(self.joints)}; accepted: each joint once")
        if not 0.0 < self.amplitude <= EXCITE_MAX_AMPLITUDE:
            out.append(f"amplitude = {self.amplitude:g} rad; accepted: (0, {EXCITE_MAX_AMPLITUDE:g}] rad")
        if not 0.0 < self.f_start < self.f_stop <= EXCITE_MAX_FREQUENCY:
            out.append(
                f"band = [{self.f_start:g}, {self.f_stop:g}] Hz; accepted: 0 < f_start < f_stop <= "
                f"{EXCITE_MAX_FREQUENCY:g} Hz"
            )
        lo, hi = EXCITE_DURATION
        if not lo <= self.seconds <= hi:
            out.append(f"seconds = {self.seconds:g}; accepted: [{lo:g}, {hi:g}] s per joint")
        return out


@dataclass(frozen=True)
class JointRecord:
    """The cycles of one joint's excitation: q(m) [rad] and u(m) [N m], (n, 3) each."""

    joint: int
    q: np.ndarray
    u: np.ndarray
    Ts: float


@dataclass(frozen=True)
class JointFit:
    """The least-squares values of one joint, with their standard errors."""

    joint: int
    inertia: float  #: J_i [kg m²]
    inertia_se: float
    viscous: float  #: b_i [N m s/rad]
    viscous_se: float
    coulomb: float  #: c_i [N m]
    coulomb_se: float
    rows: int  #: rows of the regression
    rms_residual: float  #: [N m]


@dataclass(frozen=True)
class JointEstimate:
    """A joint's fit against the controller's J_n and the band the loop tolerates."""

    fit: JointFit
    j_n: float  #: the controller's J_n,i [kg m²]
    band: tuple[float, float]  #: J / J_n the loop tolerates (smallest, largest)

    @property
    def ratio(self) -> float:
        """J_i / J_n,i."""
        return self.fit.inertia / self.j_n

    @property
    def inside(self) -> bool:
        return self.band[0] <= self.ratio <= self.band[1]

    @property
    def suggestion(self) -> str:
        if self.inside:
            return ""
        i = self.fit.joint
        return (
            f"J_{i}/J_n,{i} = {self.ratio:.3g} is outside [{self.band[0]:.3g}, {self.band[1]:.3g}]: set "
            f"robot.yaml nominal_inertia[{i - 1}] to {self.fit.inertia:.4g} (the identified J_{i})"
        )

    def as_dict(self) -> dict[str, object]:
        f = self.fit
        return {
            "joint": f.joint,
            "inertia": f.inertia,
            "inertia_se": f.inertia_se,
            "viscous": f.viscous,
            "viscous_se": f.viscous_se,
            "coulomb": f.coulomb,
            "coulomb_se": f.coulomb_se,
            "j_n": self.j_n,
            "ratio": self.ratio,
            "band": list(self.band),
            "inside": self.inside,
            "suggestion": self.suggestion,
            "rows": f.rows,
            "rms_residual": f.rms_residual,
        }


@dataclass
class Identification:
    plan: ExcitationPlan
    joints: list[JointEstimate] = field(default_factory=list)
    records: list[JointRecord] = field(default_factory=list)
    cycles: int = 0  #: loop cycles the whole run took

    def as_dict(self) -> dict[str, object]:
        p = self.plan
        return {
            "excitation": {
                "joints": list(p.joints),
                "amplitude": p.amplitude,
                "band": [p.f_start, p.f_stop],
                "seconds": p.seconds,
            },
            "cycles": self.cycles,
            "joints": [e.as_dict() for e in self.joints],
        }


# --- the band the loop tolerates -------------------------------------------------------------


def _joint_gains(
    robot: RobotConfig, cfg: ControllerConfig, i: int
) -> tuple[tuple[float, float, float], float, float]:
    poles = tuple(cfg.idob.poles[3 * i : 3 * i + 3])
    d = design_pfc(cfg.pfc.t_ref[i], robot.sample_time, cfg.pfc.coincidence_points)
    return poles, d.kp, d.kd  # type: ignore[return-value]


def tolerated_band(robot: RobotConfig, cfg: ControllerConfig) -> list[tuple[float, float]]:
    """Per joint, the J / J_n the loop tolerates (smallest, largest)."""
    out = []
    for i in range(3):
        poles, kp, kd = _joint_gains(robot, cfg, i)
        j_n = robot.nominal_inertia[i]
        out.append(
            (
                smallest_inertia_ratio(j_n, robot.sample_time, poles, kp, kd),
                largest_inertia_ratio(j_n, robot.sample_time, poles, kp, kd),
            )
        )
    return out


# --- the least squares -----------------------------------------------------------------------


def _hann(half: int) -> np.ndarray:
    w = np.hanning(2 * half + 3)[1:-1]  # 2 half + 1 taps, none zero
    return w / w.sum()


def fit_joint(rec: JointRecord, smoothing: float = 0.025, v_min: float | None = None) -> JointFit:
    """The least squares of the module text on one joint's record."""
    q, u, Ts, i = rec.q, rec.u, rec.Ts, rec.joint - 1
    if len(q) < 20:
        raise ValueError(f"joint {rec.joint}: {len(q)} cycles recorded; at least 20 needed")
    v = np.diff(q, axis=0) / Ts  # v[m-1] = v(m), m = 1 .. n-1
    a = np.diff(q, 2, axis=0) / (Ts * Ts)  # a[m-1] = a(m), m = 1 .. n-2
    v = v[:-1]  # v(m), m = 1 .. n-2
    u_prev = u[:-2]  # u(m-1), m = 1 .. n-2
    s = np.sign(v[:, i])
    others = [j for j in range(3) if j != i]
    cols = [a[:, i], v[:, i], s, *(a[:, j] for j in others)]
    half = max(1, round(smoothing / Ts))
    h = _hann(half)

    def filt(x: np.ndarray) -> np.ndarray:
        return np.convolve(x, h, mode="valid")

    X = np.column_stack([filt(c) for c in cols])
    # a held joint that does not move at all (stiction holds it) gives a coupling column of
    # zeros: leave it out rather than make XᵀX singular
    moving = np.ones(X.shape[1], dtype=bool)
    moving[3:] = np.abs(X[:, 3:]).max(axis=0) > 1e-9
    X = X[:, moving]
    y = filt(u_prev[:, i])
    speed = np.abs(v[:, i])
    if v_min is None:
        v_min = max(0.01, 0.1 * float(speed.max()))
    slowest = np.lib.stride_tricks.sliding_window_view(speed, 2 * half + 1).min(axis=1)
    keep = slowest > v_min
    X, y = X[keep], y[keep]
    n, p = X.shape
    if n < 10 * p:
        raise ValueError(
            f"joint {rec.joint}: {n} rows faster than {v_min:g} rad/s; at least {10 * p} needed "
            "(a larger amplitude or a longer excitation)"
        )
    theta, *_ = np.linalg.lstsq(X, y, rcond=None)
    r = y - X @ theta
    sigma2 = float(r @ r) / (n - p)
    cov = sigma2 * np.linalg.pinv(X.T @ X) / float(h @ h)
    se = np.sqrt(np.diag(cov))
    return JointFit(
        rec.joint,
        float(theta[0]),
        float(se[0]),
        float(theta[1]),
        float(se[1]),
        float(theta[2]),
        float(se[2]),
        n,
        float(np.sqrt(np.mean(r * r))),
    )


# --- the run ---------------------------------------------------------------------------------


def refusal(loop: ControlLoop) -> str:
    """Why an identification may not start on this loop ("": it may): the supervisor in
    fault, a stop latched, a mode other than idle, the torque limits unset."""
    sup = loop.supervisor
    if sup.mode == Mode.FAULT:
        return f"the supervisor is in fault ({sup.fault_reason}); clear the cause and send fault_reset first"
    if sup.stop_latched:
        return "a stop is latched; send resume first"
    if sup.mode != Mode.IDLE:
        return f"mode is {sup.mode.value}, not idle; identification starts from idle (zero torque)"
    return sup.torque_limits_error()


def _torque_scale(loop: ControlLoop) -> np.ndarray:
    return np.array([d.joint_torque_per_permille for d in loop.io.cfg.drives])


class _Runner:
    """Steps the loop; aborts on a stop or a fault; records what the fit needs."""

    def __init__(
        self,
        loop: ControlLoop,
        on_cycle: Callable[[ControlLoop], None] | None,
        stop_requested: Callable[[], bool] | None = None,
    ):
        self.loop, self.on_cycle, self.stop_requested = loop, on_cycle, stop_requested
        self.scale = _torque_scale(loop)
        self.cycles = 0
        self._stop_sent = False

    def step(self) -> CycleResult:
        """One cycle of the loop (a stop asked for by a signal submitted first); what it
        read and sent. IdentifyAbortedError once the supervisor is in fault or stopped."""
        lp = self.loop
        if self.stop_requested is not None and not self._stop_sent and self.stop_requested():
            # a signal asked for it: submitted here, in the loop's thread, never from the
            # handler (which could interrupt this thread inside the supervisor's lock)
            lp.supervisor.submit(Request(RequestKind.STOP))
            self._stop_sent = True
        res = lp.step()
        self.cycles += 1
        if self.on_cycle is not None:
            self.on_cycle(lp)
        sup = lp.supervisor
        if sup.mode == Mode.FAULT:
            raise IdentifyAbortedError(
                f"aborted at cycle {sup.cycle}: fault ({sup.fault_reason}); torque off"
            )
        if sup.mode == Mode.STOPPED:
            raise IdentifyAbortedError(f"aborted at cycle {sup.cycle}: stopped; torque off (send resume)")
        return res

    def settle(self, timeout: float, what: str) -> None:
        sup = self.loop.supervisor
        for _ in range(round(timeout / sup.robot.sample_time)):
            self.step()
            if sup.settled and not sup.exciting:
                return
        raise IdentifyAbortedError(f"{what}: the position did not settle within {timeout:g} s")

    def submit(self, req: Request) -> None:
        verdict = self.loop.supervisor.submit(req)
        if not verdict.ok:
            raise IdentifyAbortedError(f"the supervisor refused {req.kind}: {verdict.error}")

    def excite(self, joint: int, plan: ExcitationPlan) -> JointRecord:
        sup = self.loop.supervisor
        done = sup.excitations
        n = round(plan.seconds / sup.robot.sample_time)
        q = np.zeros((n + 8, 3))
        u = np.zeros((n + 8, 3))
        values = (joint, plan.amplitude, plan.f_start, plan.f_stop, plan.seconds)
        self.submit(Request(RequestKind.EXCITE, values))
        k = 0
        for _ in range(n + 8):
            res = self.step()
            if sup.exciting or sup.excitations > done:
                q[k] = res.reading.q
                u[k] = np.asarray(res.permille) * self.scale
                k += 1
            if sup.excitations > done:
                break
        else:
            raise IdentifyAbortedError(f"joint {joint}: the excitation did not run to its end")
        return JointRecord(joint, q[:k], u[:k], sup.robot.sample_time)


def run_identification(
    loop: ControlLoop,
    plan: ExcitationPlan,
    ctrl_cfg: ControllerConfig,
    on_cycle: Callable[[ControlLoop], None] | None = None,
    observe: int = OBSERVE_CYCLES,
    motion_done: Callable[[], None] | None = None,
    stop_requested: Callable[[], bool] | None = None,
) -> Identification:
    """The whole procedure of the module text on a started loop. ``motion_done`` is
    called once the last excitation has settled, before the fit (a real bus: zero torque
    and the drives disabled, as the loop is stepped no more); ``stop_requested`` is asked
    before every cycle (a signal's flag: the stop is submitted from the loop's thread).
    Raises
    :class:`IdentifyRefusedError` before anything moved, :class:`IdentifyAbortedError` once it has
    (the arm then at zero torque, or holding q0_ref if the position did not settle);
    ValueError for a plan out of range. Without ``motion_done`` the loop is left holding
    q0_ref as long as someone steps it."""
    bad = plan.problems()
    if bad:
        raise ValueError("; ".join(bad))
    sup = loop.supervisor
    robot = sup.robot
    band = tolerated_band(robot, ctrl_cfg)  # tens of ms: before the loop runs on deadlines
    run = _Runner(loop, on_cycle, stop_requested)
    for _ in range(observe):  # idle: zero torque; the supervisor sees the bus
        if sup.mode != Mode.IDLE:
            break
        loop.step()
        run.cycles += 1
    why = refusal(loop)
    if why:
        raise IdentifyRefusedError(why)
    for j in plan.joints:  # the range checks of excite, before anything moves
        err = sup.excite_range_error((j, plan.amplitude, plan.f_start, plan.f_stop, plan.seconds))
        if err:
            raise IdentifyRefusedError(err)
    result = Identification(plan)
    run.submit(Request(RequestKind.POSITION))
    run.settle(plan.settle_timeout, "the move to q0_ref")
    for j in plan.joints:
        log.info(
            "exciting joint %d: A = %g rad, %g-%g Hz, %g s",
            j,
            plan.amplitude,
            plan.f_start,
            plan.f_stop,
            plan.seconds,
        )
        rec = run.excite(j, plan)
        result.records.append(rec)
        run.settle(plan.settle_timeout, f"after joint {j}")
    result.cycles = run.cycles
    if motion_done is not None:
        motion_done()
    for rec in result.records:
        try:
            fit = fit_joint(rec, plan.smoothing)
        except ValueError as e:
            raise IdentifyAbortedError(str(e)) from None
        i = rec.joint - 1
        result.joints.append(JointEstimate(fit, robot.nominal_inertia[i], band[i]))
    return result


def format_report(result: Identification, robot_ts: float = 0.001) -> list[str]:
    """The human-readable report, one line per joint plus suggestions."""
    p = result.plan
    lines = [
        f"excitation: joint-reference chirp {p.f_start:g}-{p.f_stop:g} Hz, amplitude {p.amplitude:g} rad, "
        f"{p.seconds:g} s per joint ({result.cycles} cycles, {result.cycles * robot_ts:.1f} s)",
        f"{'joint':>5} {'J [kg m²]':>17} {'b [N m s/rad]':>17} {'c [N m]':>17} {'J/J_n':>7} {'band':>13}  ok",
    ]
    for e in result.joints:
        f = e.fit
        lines.append(
            f"{f.joint:>5} {f.inertia:>8.4f} ± {f.inertia_se:<6.4f} {f.viscous:>8.4f} ± {f.viscous_se:<6.4f} "
            f"{f.coulomb:>8.4f} ± {f.coulomb_se:<6.4f} {e.ratio:>7.3f} "
            f"[{e.band[0]:.2f}, {e.band[1]:.2f}]  {'yes' if e.inside else 'NO'}"
        )
    lines += [e.suggestion for e in result.joints if e.suggestion]
    return lines


__all__: Sequence[str] = (
    "ExcitationPlan",
    "Identification",
    "IdentifyAbortedError",
    "IdentifyError",
    "IdentifyRefusedError",
    "JointEstimate",
    "JointFit",
    "JointRecord",
    "fit_joint",
    "format_report",
    "refusal",
    "run_identification",
    "tolerated_band",
)
