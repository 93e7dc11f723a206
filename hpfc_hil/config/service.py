"""Service configuration (``config/service.yaml``): what ``hpfc daemon --config`` reads.

Sections: the controller and its gain set, Zenoh endpoints, where fault rings go, how
the service process is restarted, the real-time settings of the loop
(:class:`RealtimeSettings`) and the supervisor's limits and fault reaction
(:class:`SupervisorLimits`). Every value is range-checked on load; an error names the
key, the value and the accepted range. Command-line flags of ``hpfc daemon`` override
single values of the file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from hpfc_base.schema import (
    ENDPOINT_FORMS,
    ConfigError,
    choice,
    endpoint_problem,
    load_yaml,
    number,
    text,
    vector,
)

CONTROLLERS = ("proposed", "hpfc", "drac")


@dataclass(frozen=True)
class RealtimeSettings:
    """The ``realtime:`` section; each request is refused cleanly where not permitted."""

    fifo_priority: int = number(ge=0, le=99, default=0, doc="SCHED_FIFO priority; 0 = leave it")
    cpus: tuple[int, ...] = vector(None, ge=0, le=4095, min_length=0, default=(), doc="affinity; [] = all")
    lock_memory: bool = False  #: mlockall(MCL_CURRENT | MCL_FUTURE)
    read_timeout_us: int = number(
        ge=50, le=950, default=800, doc="how long a cycle waits for its TPDOs after SYNC [µs]"
    )
    switch_interval_us: int = number(
        ge=10,
        le=5000,
        default=100,
        doc="sys.setswitchinterval: how long the loop may wait for the GIL held by another thread [µs]",
    )


@dataclass(frozen=True)
class SupervisorLimits:
    """The ``supervisor:`` section of ``config/service.yaml`` (ranges checked on load)."""

    missing_cycles: int = number(ge=1, le=1000, default=3, doc="a TPDO missing this many cycles → fault")
    collision_force: float = number(gt=0.0, le=1000.0, default=30.0, doc="|F| above this → fault [N]")
    tension_force: float = number(
        gt=0.0, le=1000.0, default=1.0, doc="F below −this (the cell pulled, not pressed) → fault [N]"
    )
    cell_stale_cycles: int = number(
        ge=1, le=1000, default=3, doc="load-cell counter unchanged in this many fresh TPDOs → fault"
    )
    max_force_reference: float = number(gt=0.0, le=1000.0, default=20.0, doc="largest F_x^ref [N]")
    settle_tolerance: float = number(gt=0.0, le=0.5, default=2e-3, doc="|q - q_ref| for settled [rad]")
    settle_velocity: float = number(gt=0.0, le=10.0, default=2e-2, doc="|q̇| for settled [rad/s]")
    settle_cycles: int = number(ge=1, le=100_000, default=200, doc="settled cycles before force mode")
    torque_rate_limit: float = number(ge=0.0, le=1000.0, default=0.0, doc="max |Δτ| per cycle [N m]; 0 off")
    overrun_limit: int = number(ge=1, le=100_000, default=5, doc="consecutive overruns → fault")
    missed_limit: int = number(
        ge=1, le=100_000, default=5, doc="deadlines missed in one stall (skipped by the clock) → fault"
    )
    overrun_clear_cycles: int = number(
        ge=1,
        le=1_000_000,
        default=100,
        doc="on-time cycles in a row after which an overrun fault's cause is gone",
    )
    request_queue: int = number(
        ge=1, le=1000, default=16, doc="requests waiting for a cycle boundary; full → busy"
    )
    fault_reaction: str = choice("zero_torque", "quick_stop", default="zero_torque")
    quick_stop_damping: tuple[float, ...] = vector(
        3, ge=0.0, le=1000.0, default=(25.0, 15.0, 8.0), doc="D of the quick stop [N m s/rad]"
    )
    quick_stop_time: float = number(gt=0.0, le=10.0, default=1.0, doc="longest quick stop [s]")

    def __post_init__(self) -> None:
        if self.max_force_reference >= self.collision_force:
            raise ConfigError(
                "max_force_reference",
                self.max_force_reference,
                f"a force below collision_force ({self.collision_force:g} N)",
                "would fault the loop on its own reference",
            )


@dataclass(frozen=True)
class ServiceConfig:
    controller: str = choice(*CONTROLLERS, default="proposed")
    gain_set: str = choice("2N", "5N", default="2N", doc="gains of the baselines (hpfc, drac)")
    zenoh_listen: tuple[str, ...] = vector(
        None, default=("local",), doc="Zenoh endpoints; local: the daemon's Unix socket (the default)"
    )
    zenoh_config: str = text(
        default="zenoh.json5", doc="Zenoh config file; relative: from the service file's directory"
    )
    auth_dir: str = text(
        default="",
        doc="roles on the command channel (hpfc auth init DIR); relative: from the service file's "
        "directory; empty: none (then only Unix socket endpoints are accepted; the socket's directory "
        "decides who may connect)",
    )
    fault_dir: str = text(default="runs/faults", doc="where the ring of the last cycles goes on a fault")
    fault_dumps_keep: int = number(ge=1, le=10_000, default=20, doc="newest fault dumps kept in fault_dir")
    service_restart_tries: int = number(
        ge=1,
        le=100,
        default=5,
        doc="failed starts in a row of the service process after which the loop stops by itself "
        "(command path lost); the daemon keeps trying",
    )
    service_restart_backoff: float = number(
        ge=0.05,
        le=10.0,
        default=1.0,
        doc="wait before the first restart of the service process [s]; doubled after each failed "
        "start, up to 10 s",
    )
    realtime: RealtimeSettings = field(default_factory=RealtimeSettings)
    supervisor: SupervisorLimits = field(default_factory=SupervisorLimits)

    def __post_init__(self) -> None:
        for i, e in enumerate(self.zenoh_listen):  # the same check as the CLI's --listen/--connect
            problem = endpoint_problem(e)
            if problem:
                raise ConfigError(f"zenoh_listen[{i}]", e, ENDPOINT_FORMS, problem)


def load_service(path: str | Path | None = None) -> ServiceConfig:
    from hpfc_hil.config import default_config_dir  # noqa: PLC0415 - the package imports this module

    return load_yaml(path or default_config_dir() / "service.yaml", ServiceConfig)
