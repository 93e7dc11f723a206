# yaml-language-server: $schema=schema/bus.schema.json
# CAN bus, CANopen node ids, PDO layout and per-joint scaling.
# Real deployment: interface socketcan, channel can0, classical CAN at 1 Mbit/s.
interface: virtual            # python-can interface: virtual | socketcan | udp_multicast
channel: hpfc                 # virtual: any name; socketcan: can0 / vcan0
bitrate: 1000000              # [bit/s], classical CAN
master_node_id: 127           # heartbeat producer id of the controller PC (0x700 + id)
sync_cob_id: 0x080
heartbeat_period_ms: 100      # master and drive heartbeat period
heartbeat_misses: 3           # a node silent for this many periods is lost
rpdo_timeout_cycles: 10       # a drive that gets no RPDO for this many SYNCs disables itself
                              # (a TPDO missing at the master: service.yaml supervisor.missing_cycles)
rpdo_layout: shared           # shared: one RPDO with all three torques (drives need dummy mapping)
                              # per_drive: one RPDO per drive at 0x200 + node id
shared_rpdo_cob_id: 0x200     # COB-ID of the shared RPDO
drives:                       # joint order q1, q2, q3; TPDO1 at 0x180 + node id
  # eds: the drive's electronic data sheet (CiA 306), relative to this file's directory;
  # bring-up checks identity, device type, CST support, 0x6076, 0x608F, 0x6091 against it
  - node_id: 1
    eds: eds/hds_servo_144.eds           # HDS-144: 144 mN m motor, 100:1 harmonic drive
    encoder_counts_per_motor_rev: 8000   # 2000-line encoder, x4 quadrature
    gear_ratio: 100.0                    # harmonic drive
    motor_rated_torque_mnm: 144          # 0x6076 [mN m at the motor]; 0x6071 is per mille of it
    max_torque_permille: 1440            # 0x6072: clamp at 1440 x 0.144 x 100 / 1000 = 20.736 N m
  - node_id: 2
    eds: eds/hds_servo_144.eds
    encoder_counts_per_motor_rev: 8000
    gear_ratio: 100.0
    motor_rated_torque_mnm: 144
    max_torque_permille: 1440
  - node_id: 3
    eds: eds/hds_servo_88.eds            # HDS-88: 88 mN m motor
    encoder_counts_per_motor_rev: 8000
    gear_ratio: 100.0
    motor_rated_torque_mnm: 88           # 1440 x 0.088 x 100 / 1000 = 12.672 N m
    max_torque_permille: 1440
load_cell:
  node_id: 10                 # TPDO1 at 0x180 + node id: force INTEGER32, counter UNSIGNED8, status UNSIGNED8
  eds: eds/load_cell_lc50.eds
  newton_per_count: 1.0e-4    # force resolution [N]
  rated_force: 50.0           # beyond |F| = this the cell reports overload (status bit 0x01) [N]
