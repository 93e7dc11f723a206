"""The devices' object dictionaries come from EDS files (config/eds/, CiA 306).

The shipped files load with canopen and agree with bus.yaml; bus.yaml's ``eds`` keys
resolve relative to the file and a bad one is a config error naming key and path; the
emulated devices are built from their EDS, so a device whose EDS differs from what the
master expects (another vendor, no CST, another rated torque, encoder or gear) is refused
at bring-up, naming the node and the object, with no drive enabled; and
:func:`drivers.bus_info.read_back` reads back what the EDS declares.

Expected values are literals of CiA 301/402 (COB-ID bases, 0x6502 bit 9 = CST, data type
codes) and of bus.yaml's documentation (8000 counts per motor revolution, gear 100, rated
torque 144/144/88 mN m), never values read from the code under test.
"""

from __future__ import annotations

import dataclasses
import shutil
import struct
from pathlib import Path

import canopen
import pytest
from bus_helpers import bring_up, buses, emulator
from canopen import objectdictionary as od
from eds_edit import eds_with, eds_without

from drivers import cia402 as ds
from drivers.bring_up import BringUpError, Master
from drivers.bus_config import BusConfig, load_bus, load_eds
from drivers.bus_info import SILENT_LIMIT, format_info, read_back
from hpfc_base.paths import default_config_dir
from hpfc_base.schema import ConfigError
from sim_bus.devices import DRIVE_DEVICE_TYPE, LOAD_CELL_DEVICE_TYPE, EmulatedDrive
from sim_bus.faults import FaultPlan, NodeWindow, Window
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant

EDS_DIR = default_config_dir() / "eds"
HDS_144, HDS_88, LC_50 = (
    EDS_DIR / n for n in ("hds_servo_144.eds", "hds_servo_88.eds", "load_cell_lc50.eds")
)
VENDOR = 0x000004D2  #: the emulated devices' vendor id (no CiA-assigned one)
PRODUCTS = {HDS_144: 0x00010144, HDS_88: 0x00010088, LC_50: 0x00000404}
CST = 1 << 9  #: CiA 402 0x6502 bit 9: cyclic synchronous torque
SDO_TIMEOUT = 2.0  #: generous: the verdicts never depend on it (nothing is lost in process)


@pytest.fixture
def cfg() -> BusConfig:
    return load_bus()


def _plant(robot) -> RigidArmPlant:
    return RigidArmPlant(robot, PlantOptions(wall_x=None))


def _variant(
    tmp_path: Path, src: Path, changes: dict[tuple[str, str], str], name: str = "variant.eds"
) -> Path:
    p = tmp_path / name
    p.write_text(eds_with(src, changes))
    return p


def _with_eds(cfg: BusConfig, node: int, eds: Path) -> BusConfig:
    """``cfg`` with node ``node``'s EDS replaced."""
    if node == cfg.load_cell.node_id:
        return dataclasses.replace(cfg, load_cell=dataclasses.replace(cfg.load_cell, eds=str(eds)))
    drives = tuple(dataclasses.replace(d, eds=str(eds)) if d.node_id == node else d for d in cfg.drives)
    return dataclasses.replace(cfg, drives=drives)


# --- the shipped files ------------------------------------------------------------------


@pytest.mark.parametrize("path, node", [(HDS_144, 1), (HDS_144, 2), (HDS_88, 3), (LC_50, 10)])
def test_the_shipped_eds_files_load_with_canopen(path, node):
    """canopen.import_od reads each file: [DeviceInfo], the identity object, the
    predefined-connection-set COB-IDs ($NODEID + 0x180 / 0x200) resolved for the node,
    and the factory mapping that is not the project's (bring-up must program it)."""
    d = canopen.import_od(str(path), node)
    info = d.device_information
    assert (info.vendor_number, info.product_number) == (VENDOR, PRODUCTS[path])
    assert d[0x1018][1].default == VENDOR and d[0x1018][2].default == PRODUCTS[path]
    assert d[0x1018][4].access_type == "ro"
    assert d[0x1800][1].default == 0x180 + node
    assert d[0x1000].access_type == "ro" and d[0x1001].data_type == od.UNSIGNED8
    if path is LC_50:
        assert d[0x1000].default == 0x00000194 == LOAD_CELL_DEVICE_TYPE
        assert [d[0x1A00][i].default for i in range(3)] == [1, 0x20000020, 0]  # force only
        assert [d[i].data_type for i in (0x2000, 0x2001, 0x2002)] == [
            od.INTEGER32,
            od.UNSIGNED8,
            od.UNSIGNED8,
        ]
        assert 0x1400 not in d and 0x0003 not in d  # no RPDO, no dummies
        return
    assert d[0x1000].default == 0x00020192 == DRIVE_DEVICE_TYPE  # CiA 402 servo drive
    assert d[0x1400][1].default == 0x200 + node
    assert [d[0x1600][i].default for i in range(4)] == [2, 0x60400010, 0x60710010, 0]  # controlword, target
    assert [d[0x1A00][i].default for i in range(4)] == [2, 0x60410010, 0x60640020, 0]  # statusword, position
    # CiA 301 dummy objects 0x0002-0x0007 (INTEGER8/16/32, UNSIGNED8/16/32), declared in [DummyUsage]
    assert [d[i].data_type for i in range(2, 8)] == [2, 3, 4, 5, 6, 7]
    assert 0x0001 not in d
    assert d[0x6502].default & CST and d[0x6502].data_type == od.UNSIGNED32
    assert (d[0x6072].default, d[0x6072].min, d[0x6072].max) == (1000, 0, 3000)
    for index in (0x6040, 0x6041, 0x6064, 0x6071, 0x6077):
        assert d[index].pdo_mappable, hex(index)
    assert not d[0x6076].pdo_mappable and d[0x6076].access_type == "ro"


def test_the_shipped_drive_eds_agree_with_bus_yaml(cfg):
    """0x6076 = 144, 144, 88 mN m; 0x608F = 8000 increments per motor revolution; 0x6091 =
    100 motor revolutions per shaft revolution; drives 1 and 2 are one product, 3 another."""
    assert [Path(d.eds).name for d in cfg.drives] == [HDS_144.name, HDS_144.name, HDS_88.name]
    assert Path(cfg.load_cell.eds).name == LC_50.name
    for d, rated in zip(cfg.drives, (144, 144, 88), strict=True):
        x = load_eds(cfg.eds_for(d.node_id), d.node_id)
        assert x[0x6076].default == rated == d.motor_rated_torque_mnm
        assert (x[0x608F][1].default, x[0x608F][2].default) == (8000, 1)
        assert d.encoder_counts_per_motor_rev == 8000
        assert (x[0x6091][1].default, x[0x6091][2].default) == (100, 1)
        assert d.gear_ratio == 100.0


def test_load_eds_gives_each_caller_its_own_dictionary():
    a, b = load_eds(HDS_144, 1), load_eds(HDS_144, 1)
    a[0x6076].default = 1
    assert b[0x6076].default == 144 and load_eds(HDS_144, 1)[0x6076].default == 144
    assert load_eds(HDS_144, 2)[0x1800][1].default == 0x182


# --- bus.yaml's eds keys ----------------------------------------------------------------


def _config_copy(tmp_path: Path) -> Path:
    d = tmp_path / "cfg"
    d.mkdir()
    shutil.copy(default_config_dir() / "bus.yaml", d / "bus.yaml")
    shutil.copytree(EDS_DIR, d / "eds")
    return d


def test_eds_paths_resolve_relative_to_bus_yaml(tmp_path, cfg):
    d = _config_copy(tmp_path)
    other = load_bus(d / "bus.yaml")
    assert [other.eds_for(n) for n in (1, 2, 3, 10)] == [
        d / "eds" / "hds_servo_144.eds",
        d / "eds" / "hds_servo_144.eds",
        d / "eds" / "hds_servo_88.eds",
        d / "eds" / "load_cell_lc50.eds",
    ]
    assert cfg.eds_for(3) == HDS_88 and cfg.eds_for(3).is_absolute()
    with pytest.raises(ConfigError) as ei:
        cfg.eds_for(4)
    assert str(ei.value) == (
        "node_id = 4 has no EDS; accepted: the node id of a drive or the load cell in bus.yaml: "
        "one of 1, 2, 3, 10"
    )


def test_a_missing_eds_is_a_config_error_naming_the_key_and_the_path(tmp_path):
    d = _config_copy(tmp_path)
    (d / "eds" / "hds_servo_88.eds").unlink()
    with pytest.raises(ConfigError) as ei:
        load_bus(d / "bus.yaml")
    msg = str(ei.value)
    assert msg.startswith(
        f"bus.yaml: drives[2].eds = 'eds/hds_servo_88.eds' names {d / 'eds' / 'hds_servo_88.eds'}, "
        "which cannot be read (No such file or directory)"
    ), msg
    assert msg.endswith("accepted: an EDS file (CiA 306), relative to the directory of bus.yaml or absolute")


@pytest.mark.parametrize(
    "text, problem",
    [
        ("this is not an INI file\n", "is not a readable EDS (File contains no section headers."),
        ("[1000]\nParameterName=Device type\n", "is not a readable EDS ("),  # no DataType / AccessType
        (None, "has no [DeviceInfo] ProductNumber"),
    ],
    ids=["no-sections", "incomplete-object", "no-product-number"],
)
@pytest.mark.filterwarnings(
    "ignore:The .warn. method is deprecated:DeprecationWarning"
)  # canopen, no [DeviceInfo]
def test_an_unparsable_eds_is_a_config_error_naming_the_key_and_the_path(tmp_path, text, problem):
    d = _config_copy(tmp_path)
    cell = d / "eds" / "load_cell_lc50.eds"
    if text is None:
        text = "\n".join(x for x in cell.read_text().splitlines() if not x.startswith("ProductNumber="))
    cell.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_bus(d / "bus.yaml")
    assert str(ei.value).startswith(
        f"bus.yaml: load_cell.eds = 'eds/load_cell_lc50.eds' names {cell}, which {problem}"
    ), str(ei.value)


def test_a_missing_eds_key_is_a_config_error(tmp_path):
    d = _config_copy(tmp_path)
    f = d / "bus.yaml"
    f.write_text(f.read_text().replace("  eds: eds/load_cell_lc50.eds\n", ""))
    with pytest.raises(ConfigError, match=r"^bus.yaml: load_cell.eds is missing; accepted: a string$"):
        load_bus(f)


# --- bring-up against devices built from (modified) EDS ---------------------------------


def _refused(robot, master_cfg: BusConfig, device_cfg: BusConfig) -> tuple[BringUpError, object]:
    with buses(2) as (mbus, ebus):
        emu = emulator(ebus, device_cfg, _plant(robot))
        with pytest.raises(BringUpError) as ei:
            bring_up(mbus, emu, master_cfg, sdo_timeout=SDO_TIMEOUT)
    assert not any(d.sm.torque_enabled for d in emu.drives)  # no drive left enabled
    assert [d.sm.state for d in emu.drives] == [ds.State.SWITCH_ON_DISABLED] * 3
    return ei.value, emu


#: (node, EDS of the device, changes, expected message)
DEVICE_VARIANTS = {
    "another vendor": (
        2,
        HDS_144,
        {("DeviceInfo", "VendorNumber"): "0x000004D3", ("1018sub1", "DefaultValue"): "0x000004D3"},
        "node 2: identity 0x1018:01 (vendor id): 0x000004D3, its EDS hds_servo_144.eds says 0x000004D2",
    ),
    "no CST": (
        2,
        HDS_144,
        {("6502", "DefaultValue"): "0x00000180"},  # CSP and CSV (bits 7, 8), no CST
        "node 2: supported drive modes 0x6502: 0x00000180 has no bit 9 (cyclic synchronous torque)",
    ),
    "another rated torque": (
        3,
        HDS_88,
        {("6076", "DefaultValue"): "90"},
        "node 3: rated torque 0x6076: 90 mN m, bus.yaml says 88 mN m",
    ),
    "another encoder": (
        1,
        HDS_144,
        {("608Fsub1", "DefaultValue"): "4096"},
        "node 1: position encoder resolution 0x608F: 4096 increments per 1 motor revolution(s), "
        "bus.yaml says 8000 (encoder_counts_per_motor_rev)",
    ),
    "another gear": (
        2,
        HDS_144,
        {("6091sub1", "DefaultValue"): "160"},
        "node 2: gear ratio 0x6091: 160 motor revolutions per 1 shaft revolution(s), "
        "bus.yaml says 100 (gear_ratio)",
    ),
    "another device type": (
        1,
        HDS_144,
        {("1000", "DefaultValue"): "0x00030192"},  # CiA 402, but another kind of drive
        "node 1: device type 0x1000: 0x00030192, its EDS hds_servo_144.eds says 0x00020192",
    ),
}


@pytest.mark.parametrize("case", list(DEVICE_VARIANTS))
def test_a_device_built_from_a_modified_eds_is_refused_naming_node_and_object(robot, cfg, tmp_path, case):
    """The emulated device takes identity, device type, 0x6502, 0x6076, 0x608F and 0x6091
    from its EDS; the master checks them against its own EDS and bus.yaml."""
    node, src, changes, expected = DEVICE_VARIANTS[case]
    device_cfg = _with_eds(cfg, node, _variant(tmp_path, src, changes))
    err, _ = _refused(robot, cfg, device_cfg)
    assert err.node_id == node
    assert str(err).startswith(expected), str(err)


def test_a_144_drive_where_bus_yaml_names_an_88_one_is_refused_by_its_product_code(robot, cfg):
    err, _ = _refused(robot, cfg, _with_eds(cfg, 3, HDS_144))
    assert err.node_id == 3
    assert str(err).startswith(
        "node 3: identity 0x1018:02 (product code): 0x00010144, its EDS hds_servo_88.eds says 0x00010088"
    )


def test_the_master_checks_against_the_eds_bus_yaml_names(robot, cfg, tmp_path):
    """The shipped device, the master told (by its EDS) to expect another vendor."""
    eds = _variant(tmp_path, LC_50, {("DeviceInfo", "VendorNumber"): "0x00000099"})
    err, _ = _refused(robot, _with_eds(cfg, 10, eds), cfg)
    assert err.node_id == 10
    assert str(err).startswith(
        "node 10: identity 0x1018:01 (vendor id): 0x000004D2, its EDS variant.eds says 0x00000099"
    )


def test_a_drive_whose_eds_has_no_dummy_mapping_refuses_the_shared_rpdo(robot, cfg, tmp_path):
    """Dummy mapping is what the EDS's [DummyUsage] offers: without it the shared RPDO's
    entry 0x00030010 is refused (CiA 301 abort 0x06040041) and bring-up names it."""
    changes = {("DummyUsage", f"Dummy{i:04d}"): "0" for i in range(2, 8)}
    err, _ = _refused(robot, cfg, _with_eds(cfg, 1, _variant(tmp_path, HDS_144, changes)))
    assert err.node_id == 1
    assert str(err) == "node 1: object 0x1600:02: SDO abort 0x06040041 (Object cannot be mapped to the PDO)"


def test_the_max_torque_range_is_the_eds_high_limit(cfg, tmp_path):
    """0x6072's HighLimit in the EDS is what the device accepts: 2000 here, not 3000."""
    drive = EmulatedDrive(
        cfg.drives[0], serial=1, eds=_variant(tmp_path, HDS_144, {("6072", "HighLimit"): "2000"})
    )
    drive.store.set_data(0x6072, 0, struct.pack("<H", 2000), check_writable=True)
    with pytest.raises(canopen.SdoAbortedError) as ei:
        drive.store.set_data(0x6072, 0, struct.pack("<H", 2001), check_writable=True)
    assert ei.value.code == 0x06090030
    assert drive.store[0x6072, 0] == 2000


def test_the_unmodified_eds_brings_up_and_the_report_says_what_was_read(robot, cfg):
    with buses(2) as (mbus, ebus):
        emu = emulator(ebus, cfg, _plant(robot))
        report = bring_up(mbus, emu, cfg, sdo_timeout=SDO_TIMEOUT)
    assert [d.sm.state for d in emu.drives] == [ds.State.OPERATION_ENABLED] * 3
    assert sorted(report.nodes) == [1, 2, 3, 10]
    for n, eds in ((1, HDS_144), (2, HDS_144), (3, HDS_88)):
        r = report.nodes[n]
        assert r.eds == eds and r.device_type == 0x00020192
        assert (r.identity.vendor_id, r.identity.product_code) == (VENDOR, PRODUCTS[eds])
        assert r.identity.serial == 1000 + n - 1  # the device's own serial, not the EDS's 0
        assert r.supported_modes is not None and r.supported_modes & CST
        assert r.encoder_resolution == (8000, 1) and r.gear_ratio == (100, 1)
        assert r.skipped == ()
    cell = report.nodes[10]
    assert (cell.eds, cell.device_type, cell.identity.product_code) == (LC_50, 0x00000194, 0x404)
    assert cell.supported_modes is None and cell.encoder_resolution is None
    assert report.rated_torque_mnm == {1: 144, 2: 144, 3: 88}


def test_a_drive_without_a_gear_ratio_is_brought_up_with_the_check_skipped(robot, cfg, tmp_path):
    """0x6091 is optional (a drive need not know the gear on its motor): a drive that refuses
    it (an SDO abort: it has no such object) skips the check, the report says so, and the
    bring-up goes on. The master asks whatever the EDS says: one upload of 0x6091:01 to that
    node, none of 0x6091:02."""
    eds = tmp_path / "no_gear.eds"
    eds.write_text(eds_without(HDS_88.read_text(), 0x6091))
    assert 0x6091 not in canopen.import_od(str(eds), 3) and 0x608F in canopen.import_od(str(eds), 3)
    c = _with_eds(cfg, 3, eds)
    with buses(3) as (mbus, ebus, sniff):
        emu = emulator(ebus, c, _plant(robot))
        report = bring_up(mbus, emu, c, sdo_timeout=SDO_TIMEOUT)
        frames = []
        while (m := sniff.recv(0)) is not None:
            frames.append((m.arbitration_id, bytes(m.data)))
    assert [d.sm.state for d in emu.drives] == [ds.State.OPERATION_ENABLED] * 3
    assert report.nodes[3].gear_ratio is None
    assert report.nodes[3].skipped == (
        "gear ratio 0x6091: SDO abort 0x06020000 (Object does not exist); "
        "bus.yaml's gear_ratio 100 unchecked",
    )
    assert report.nodes[2].gear_ratio == (100, 1)

    def gear_uploads(node: int) -> int:
        return sum(1 for c_, d in frames if c_ == 0x600 + node and d[0] == 0x40 and d[1:3] == b"\x91\x60")

    assert (gear_uploads(2), gear_uploads(3)) == (2, 1)


def test_a_drive_with_another_gear_is_refused_even_if_the_masters_eds_omits_0x6091(robot, cfg, tmp_path):
    """The master's EDS leaves 0x6091 out, the drive has it with 160:1 where bus.yaml says
    100: the ratio scales every torque and the clamp, so bring-up asks the drive and refuses."""
    master_eds = tmp_path / "no_gear.eds"
    master_eds.write_text(eds_without(HDS_144.read_text(), 0x6091))
    device_eds = _variant(tmp_path, HDS_144, {("6091sub1", "DefaultValue"): "160"})
    err, _ = _refused(robot, _with_eds(cfg, 1, master_eds), _with_eds(cfg, 1, device_eds))
    assert err.node_id == 1
    assert str(err).startswith("node 1: gear ratio 0x6091: 160 motor revolutions per 1 shaft revolution(s)")


# --- bus_info.read_back -----------------------------------------------------------------


def test_read_back_returns_the_eds_values_of_the_emulated_drive(robot, cfg):
    """Every readable object of the HDS-144 EDS from 0x1000 on, in order, as the EDS's
    default; the device's own serial and statusword (switch on disabled) excepted."""
    expected = load_eds(HDS_144, 1)
    with buses(2) as (mbus, ebus):
        emu = emulator(ebus, cfg, _plant(robot))
        emu.power_on()
        with emu.serving():
            readings = read_back(mbus, cfg, 1, timeout=SDO_TIMEOUT)
    assert all(r.ok for r in readings), [r for r in readings if not r.ok]
    got = {(r.index, r.subindex): r.value for r in readings}
    assert got[0x6076, 0] == 144 and got[0x6502, 0] & CST
    assert (got[0x608F, 1], got[0x6091, 1], got[0x1400, 1], got[0x1008, 0]) == (8000, 100, 0x201, "HDS-144")
    assert got[0x1018, 4] == 1000 and got[0x6041, 0] == 0x0240
    want = {}
    for index in sorted(expected.indices):
        obj = expected.indices[index]
        for var in [obj] if isinstance(obj, od.ODVariable) else [obj[s] for s in sorted(obj.subindices)]:
            if index >= 0x1000 and var.readable:
                want[var.index, var.subindex] = var.default
    want[0x1018, 4], want[0x6041, 0] = 1000, 0x0240
    assert list(got) == list(want) and got == want
    r = next(r for r in readings if (r.index, r.subindex) == (0x6076, 0))
    assert (r.name, r.data_type_name, r.access) == ("Motor rated torque", "UNSIGNED32", "ro")
    table = format_info(readings)
    assert (
        "0x6076:00  Motor rated torque" in table
        and table.splitlines()[-1] == f"{len(want)} objects, {len(want)} read"
    )
    line = next(x for x in table.splitlines() if x.startswith("0x6502:00"))
    assert line.split()[-2:] == ["0x00000200", "(512)"]


def test_read_back_through_a_masters_network_after_bring_up(robot, cfg):
    with buses(2) as (mbus, ebus):
        emu = emulator(ebus, cfg, _plant(robot))
        emu.power_on()
        with emu.serving(), Master(mbus, cfg, sdo_timeout=SDO_TIMEOUT) as m:
            m.bring_up()
            readings = read_back(m.network, cfg, 10, timeout=SDO_TIMEOUT)
    got = {(r.index, r.subindex): r.value for r in readings}
    assert all(r.ok for r in readings)
    # what bring-up programmed: the project's TPDO, heartbeat 100 ms
    assert [got[0x1A00, i] for i in range(4)] == [3, 0x20000020, 0x20010008, 0x20020008]
    assert got[0x1017, 0] == 100 and got[0x1018, 2] == 0x404


def test_read_back_reports_an_object_the_device_refuses_with_the_abort_text(robot, cfg, tmp_path):
    """An EDS that declares an object the device lacks (0x1009 here): that reading is the
    SDO abort, the others are values."""
    text = LC_50.read_text() + (
        "\n[1009]\nParameterName=Manufacturer hardware version\nObjectType=0x7\nDataType=0x0009\n"
        "AccessType=const\nDefaultValue=A\nPDOMapping=0\n"
    )
    eds = tmp_path / "more.eds"
    eds.write_text(text)
    with buses(2) as (mbus, ebus):
        emu = emulator(ebus, cfg, _plant(robot))
        emu.power_on()
        with emu.serving():
            readings = read_back(mbus, _with_eds(cfg, 10, eds), 10, timeout=SDO_TIMEOUT)
    bad = [r for r in readings if not r.ok]
    assert [(r.index, r.error) for r in bad] == [(0x1009, "SDO abort 0x06020000 (Object does not exist)")]
    assert "0x1009:00  Manufacturer hardware version" in format_info(readings)


def test_read_back_of_a_silent_node_stops_asking_after_a_few_timeouts(robot, cfg):
    """A node that never answers costs SILENT_LIMIT uploads of one attempt each, not one
    per object: the rest are reported as not read."""
    plan = FaultPlan(silence=(NodeWindow(3, Window(0)),))
    with buses(3) as (mbus, ebus, sniff):
        emu = emulator(ebus, cfg, _plant(robot), plan)
        emu.power_on()
        with emu.serving():
            readings = read_back(mbus, cfg, 3, timeout=0.05)
        uploads = 0
        while (m := sniff.recv(0)) is not None:
            uploads += m.arbitration_id == 0x603 and m.data[0] == 0x40
    assert uploads == SILENT_LIMIT == 3
    assert len(readings) == 52 and not any(r.ok for r in readings)
    assert [r.error.startswith("no SDO response") for r in readings[:3]] == [True] * 3
    assert {r.error for r in readings[3:]} == {"not read: no SDO response to the last 3 requests"}
