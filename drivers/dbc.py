"""A DBC file of the bus's cyclic traffic, generated from ``config/bus.yaml``.

The messages come from the same tables the codec uses (:func:`drivers.pdo.layouts_for`,
:mod:`drivers.bus_config`), so a DBC written here decodes exactly what the master and the
emulated devices send; a candump log of a run (:class:`drivers.bus_open.BusTap`) can be
read with any DBC tool (cantools, SavvyCAN, Vector's CANdb++) in SI units:

* ``SYNC`` (``sync_cob_id``, DLC 0) from the master;
* the RPDO from the master: ``RPDO_target_torque`` (``rpdo_layout: shared``, one frame
  with ``driveN_target_torque`` of every drive) or ``driveN_RPDO1`` (``per_drive``), in
  N.m at the joint;
* ``driveN_TPDO1`` (0x180 + id): ``driveN_statusword`` (raw), ``driveN_position_actual``
  [rad], ``driveN_torque_actual`` [N.m];
* ``load_cell_TPDO1``: ``load_cell_force`` [N], ``load_cell_counter``,
  ``load_cell_status`` (a value table of its bits, :data:`CELL_STATUS_NAMES`);
* ``driveN_EMCY``, ``load_cell_EMCY`` (0x80 + id): error code, error register, 5 vendor
  bytes;
* ``driveN_heartbeat``, ``load_cell_heartbeat``, ``master_heartbeat`` (0x700 + id): the
  NMT state (value table :data:`NMT_STATE_NAMES`).

``N`` is the joint (drive1 is q1), whatever its node id; each message's comment gives the
node id. Every signal is little-endian (Intel), as CANopen maps its objects; the scaling
is bus.yaml's: target and actual torque per mille of 0x6076 times
:attr:`~drivers.bus_config.DriveConfig.joint_torque_per_permille`, position in encoder
counts over :attr:`~drivers.bus_config.DriveConfig.counts_per_rad`, force in counts times
``newton_per_count``.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from cantools.database.can import Database, Message, Node, Signal
from cantools.database.conversion import BaseConversion

from drivers.bus_config import EMCY_BASE, HEARTBEAT_BASE, BusConfig, DriveConfig
from drivers.cia301 import NMT_STATE_NAMES
from drivers.pdo import (
    CELL_FROZEN,
    CELL_OK,
    CELL_OVERLOAD,
    FORCE,
    POSITION,
    TORQUE_ACT,
    TORQUE_TARGET,
    MappedObject,
    PdoLayout,
    layouts_for,
)

#: node names in the DBC (``BU_``)
MASTER, LOAD_CELL = "master", "load_cell"

#: the NMT state byte of a heartbeat (CiA 301 §7.2.8.3.2.1)

#: the load cell's status byte (docs/bus.md): every combination of its two bits
CELL_STATUS_NAMES: dict[int, str] = {
    CELL_OK: "ok",
    CELL_OVERLOAD: "overload",
    CELL_FROZEN: "not updated",
    CELL_OVERLOAD | CELL_FROZEN: "overload, not updated",
}

TORQUE_UNIT, ANGLE_UNIT, FORCE_UNIT = "N.m", "rad", "N"


def drive_name(joint: int) -> str:
    """The DBC name of the drive of joint ``joint`` (0-based): drive1 for q1."""
    return f"drive{joint + 1}"


def _signal(
    name: str,
    start: int,
    obj_bits: int,
    signed: bool,
    receivers: list[str],
    scale: float = 1,
    unit: str | None = None,
    choices: dict[int, str] | None = None,
    limit: float | None = None,
    comment: str | None = None,
) -> Signal:
    return Signal(
        name,
        start,
        obj_bits,
        byte_order="little_endian",
        is_signed=signed,
        conversion=BaseConversion.factory(scale=scale, choices=choices),  # type: ignore[arg-type]
        minimum=-limit if limit is not None else None,
        maximum=limit,
        unit=unit,
        receivers=receivers,
        comment=comment,
    )


#: how a mapped object's raw value becomes SI: (scale, unit) by object index, per device
Scaling = dict[int, tuple[float, str]]


def _drive_scaling(d: DriveConfig) -> Scaling:
    torque = (d.joint_torque_per_permille, TORQUE_UNIT)
    return {
        POSITION.index: (1.0 / d.counts_per_rad, ANGLE_UNIT),
        TORQUE_ACT.index: torque,
        TORQUE_TARGET.index: torque,
    }


def _pdo_signals(
    layout: PdoLayout,
    names: list[str],
    scaling: list[Scaling],
    receivers: list[str],
    choices: dict[int, dict[int, str]] | None = None,
    limits: list[dict[int, float]] | None = None,
) -> list[Signal]:
    """The signals of one PDO: one per mapped object that carries a value, at its bit offset
    (dummies take their bits and no signal). ``names``, ``scaling`` and ``limits``: per
    value object, in frame order."""
    out: list[Signal] = []
    start = 0
    k = 0
    for obj in layout.objects:
        if not obj.is_dummy:
            scale, unit = scaling[k].get(obj.index, (1.0, ""))
            out.append(
                _signal(
                    names[k],
                    start,
                    obj.bits,
                    obj.signed,
                    receivers,
                    scale=scale,
                    unit=unit or None,
                    choices=(choices or {}).get(obj.index),
                    limit=limits[k].get(obj.index) if limits else None,
                    comment=_object_comment(obj),
                )
            )
            k += 1
        start += obj.bits
    return out


def _object_comment(obj: MappedObject) -> str:
    kind = "INTEGER" if obj.signed else "UNSIGNED"
    return f"object 0x{obj.index:04X}:{obj.subindex:02X} ({obj.name}, {kind}{obj.bits})"


def _emcy(cob: int, sender: str, node_id: int) -> Message:
    return Message(
        cob,
        f"{sender}_EMCY",
        8,
        [
            _signal(
                f"{sender}_emcy_error_code", 0, 16, False, [MASTER], comment="CiA 301 emergency error code"
            ),
            _signal(f"{sender}_emcy_error_register", 16, 8, False, [MASTER], comment="object 0x1001"),
            _signal(f"{sender}_emcy_vendor", 24, 40, False, [MASTER], comment="manufacturer-specific bytes"),
        ],
        senders=[sender],
        comment=f"EMCY of node {node_id}",
    )


def _heartbeat(node_id: int, sender: str, receivers: list[str], period_ms: int, comment: str) -> Message:
    return Message(
        HEARTBEAT_BASE + node_id,
        f"{sender}_heartbeat",
        1,
        [_signal(f"{sender}_nmt_state", 0, 8, False, receivers, choices=NMT_STATE_NAMES)],
        senders=[sender],
        cycle_time=period_ms,
        comment=f"heartbeat of node {node_id}: {comment}",
    )


def database(cfg: BusConfig, sync_period_ms: int | None = None) -> Database:
    """The cantools database of ``cfg``'s cyclic traffic. ``sync_period_ms``: the SYNC
    period (the control loop's, robot.yaml's ``sample_time``), written as the cycle time of
    the SYNC and the PDOs; None leaves it out."""
    lay = layouts_for(cfg)
    drives = [drive_name(i) for i in range(len(cfg.drives))]
    scalings = [_drive_scaling(d) for d in cfg.drives]
    limits = [{TORQUE_TARGET.index: d.max_joint_torque} for d in cfg.drives]
    msgs: list[Message] = [
        Message(
            cfg.sync_cob_id,
            "SYNC",
            0,
            [],
            senders=[MASTER],
            cycle_time=sync_period_ms,
            comment="SYNC: each node samples and sends its TPDO; each drive applies the RPDO received before",
        )
    ]
    if lay.shared_frame is not None:
        msgs.append(
            Message(
                lay.shared_frame.cob_id,
                "RPDO_target_torque",
                lay.shared_frame.dlc,
                _pdo_signals(
                    lay.shared_frame,
                    [f"{n}_target_torque" for n in drives],
                    scalings,
                    drives,
                    limits=limits,
                ),
                senders=[MASTER],
                cycle_time=sync_period_ms,
                comment="target torque 0x6071 of every drive (drive n maps slot n and dummies in the others)",
            )
        )
    else:
        for i, (rpdo, name) in enumerate(zip(lay.drive_rpdo, drives, strict=True)):
            msgs.append(
                Message(
                    rpdo.cob_id,
                    f"{name}_RPDO1",
                    rpdo.dlc,
                    _pdo_signals(rpdo, [f"{name}_target_torque"], [scalings[i]], [name], limits=[limits[i]]),
                    senders=[MASTER],
                    cycle_time=sync_period_ms,
                    comment=f"RPDO1 of node {cfg.drives[i].node_id}",
                )
            )
    for i, (tpdo, name) in enumerate(zip(lay.drive_tpdo, drives, strict=True)):
        msgs.append(
            Message(
                tpdo.cob_id,
                f"{name}_TPDO1",
                tpdo.dlc,
                _pdo_signals(tpdo, [f"{name}_{o.name}" for o in tpdo.values], [scalings[i]] * 3, [MASTER]),
                senders=[name],
                cycle_time=sync_period_ms,
                comment=f"TPDO1 of node {cfg.drives[i].node_id}, sampled at SYNC",
            )
        )
    cell = lay.load_cell_tpdo
    cell_scaling: Scaling = {FORCE.index: (cfg.load_cell.newton_per_count, FORCE_UNIT)}
    msgs.append(
        Message(
            cell.cob_id,
            f"{LOAD_CELL}_TPDO1",
            cell.dlc,
            _pdo_signals(
                cell,
                [f"{LOAD_CELL}_{o.name}" for o in cell.values],
                [cell_scaling] * len(cell.values),
                [MASTER],
                choices={o.index: CELL_STATUS_NAMES for o in cell.values if o.name == "status"},
            ),
            senders=[LOAD_CELL],
            cycle_time=sync_period_ms,
            comment=f"TPDO1 of node {cfg.load_cell.node_id}, sampled at SYNC",
        )
    )
    devices = [(d.node_id, name) for d, name in zip(cfg.drives, drives, strict=True)]
    devices.append((cfg.load_cell.node_id, LOAD_CELL))
    msgs += [_emcy(EMCY_BASE + n, name, n) for n, name in devices]
    hb = cfg.heartbeat_period_ms
    after = f"every {hb} ms once bring-up has set 0x1017 (boot-up, 0, once at power-on)"
    msgs += [_heartbeat(n, name, [MASTER], hb, after) for n, name in devices]
    consumed = f"every {hb} ms; each drive faults after {cfg.heartbeat_misses} periods without it"
    msgs.append(_heartbeat(cfg.master_node_id, MASTER, drives, hb, consumed))
    nodes = [Node(MASTER, comment=f"the controller PC, node {cfg.master_node_id}")]
    nodes += [
        Node(name, comment=f"CiA 402 drive of q{i + 1}, node {cfg.drives[i].node_id}")
        for i, name in enumerate(drives)
    ]
    nodes.append(Node(LOAD_CELL, comment=f"load cell, node {cfg.load_cell.node_id}"))
    _check_unique(s.name for m in msgs for s in m.signals)
    return Database(messages=msgs, nodes=nodes, version="")


def _check_unique(names: Iterable[str]) -> None:
    seen: set[str] = set()
    for n in names:
        if n in seen:
            raise ValueError(f"signal name {n!r} appears twice in the DBC; accepted: unique names")
        seen.add(n)


def dbc_text(cfg: BusConfig, sync_period_ms: int | None = None) -> str:
    """The DBC file of ``cfg``'s cyclic traffic, as text (see :func:`database`)."""
    return database(cfg, sync_period_ms).as_dbc_string()


def write_dbc(cfg: BusConfig, path: str | Path, sync_period_ms: int | None = None) -> Path:
    """Write :func:`dbc_text` to ``path`` (CRLF line ends, as cantools writes a DBC);
    returns the path."""
    out = Path(path)
    out.write_text(dbc_text(cfg, sync_period_ms), encoding="utf-8", newline="")
    return out
