# yaml-language-server: $schema=schema/service.schema.json
# hpfc daemon: controller, Zenoh, real-time settings, supervisor limits and fault reaction.
# `hpfc daemon --config config/service.yaml`; flags of `hpfc daemon` override single values.
controller: proposed          # proposed | hpfc | drac
gain_set: 2N                  # gains of the baselines: 2N | 5N (the paper's Table II)
# commands, telemetry, status. local: the daemon's Unix socket ($HPFC_RUNTIME_DIR, else
# /run/hpfc, else $XDG_RUNTIME_DIR/hpfc, else /tmp/hpfc-UID; zenoh.sock), which only the
# daemon's user can create. Any other endpoint, loopback TCP/UDP included, needs auth_dir
# (hpfc auth init); off loopback tls/ or quic/ with mTLS (config/zenoh-lab.json5).
zenoh_listen: [local]
zenoh_config: zenoh.json5     # relative to this file's directory; zenoh-lab.json5 for a lab network
fault_dir: runs/faults        # ring of the last 500 cycles, one .npz per fault (checked writable at start)
fault_dumps_keep: 20          # newest dumps kept there (fault-<UTC time>-cycle<N>.npz); older ones deleted
# the service process (Zenoh, commands, telemetry) is started again whenever it ends while the
# daemon runs; after this many failed starts in a row the loop stops by itself (fault
# "command path lost", the fault reaction below) and the daemon keeps trying
service_restart_tries: 5      # 1-100
service_restart_backoff: 1.0  # wait before the first restart [s], 0.05-10; doubled after each failure, up to 10 s

realtime:
  fifo_priority: 0            # SCHED_FIFO 1-99 (the unit grants 80 via LimitRTPRIO); 0: leave it
  cpus: []                    # CPU affinity of the loop, e.g. [1] on an isolated core; []: all
  lock_memory: false          # mlockall(MCL_CURRENT | MCL_FUTURE)
  read_timeout_us: 800        # how long a cycle waits for its TPDOs after SYNC [µs], 50-950
  switch_interval_us: 100     # sys.setswitchinterval: longest wait of the woken loop for the GIL [µs]

supervisor:
  missing_cycles: 3           # a node's TPDO missing this many cycles in a row -> fault
  collision_force: 30.0       # |F| above this -> fault [N]
  tension_force: 1.0          # F below -this -> fault [N]: the tip only presses; a pull means the
                              #   tip caught, or the cell is miswired or not tared
  cell_stale_cycles: 3        # load-cell counter unchanged in this many fresh TPDOs -> fault
  max_force_reference: 20.0   # largest F_x^ref accepted [N]; below collision_force
  settle_tolerance: 2.0e-3    # |q - q_ref| for "settled" [rad]
  settle_velocity: 2.0e-2     # |dq| for "settled" (and "at rest" after a quick stop) [rad/s]
  settle_cycles: 200          # settled this long before force mode is accepted [cycles]
  torque_rate_limit: 0.0      # max |d tau| per cycle [N m]; 0: off
  overrun_limit: 5            # consecutive deadline overruns -> fault
  missed_limit: 5             # deadlines missed in one stall (the clock skips them) -> fault
  overrun_clear_cycles: 100   # on-time cycles in a row after which an overrun fault may be reset
  request_queue: 16           # requests waiting for a cycle boundary; a full queue answers "busy"
  fault_reaction: zero_torque # zero_torque | quick_stop (brake with -D dq, then zero torque;
                              #   bus faults and a non-finite state always get zero torque)
  quick_stop_damping: [25.0, 15.0, 8.0]   # D [N m s/rad], ~0.1 s time constant with J_n
  quick_stop_time: 1.0        # longest quick stop [s]
