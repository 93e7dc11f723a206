"""The exit codes of every ``hpfc`` verb, one table for the CLI, the daemon and the bus
tools (docs/cli.md's table and ``hpfc --help`` list them)."""

from __future__ import annotations

EXIT_OK, EXIT_REFUSED, EXIT_USAGE, EXIT_CONFIG, EXIT_NO_DAEMON = 0, 1, 2, 3, 4
#: returned by ``hpfc daemon`` (:func:`hpfc_hil.service.daemon.run_daemon`); 5 also by
#: ``hpfc sim`` and ``hpfc bus``
EXIT_BUS, EXIT_ZENOH, EXIT_INTERNAL = 5, 6, 7
#: the service process only (the loop's process is gone; systemd never sees it)
EXIT_LOOP_GONE = 8
#: ``hpfc daemon``: the bus has a master already (another daemon holds its lock, or a
#: SYNC, RPDO, NMT or SDO request of another master was heard); no frame was sent
EXIT_BUS_TAKEN = 9
#: ``hpfc calibrate``, ``hpfc reproduce --cluster`` and the sweeps: the distributed engine
#: named by ``--cluster`` cannot be reached (or lost its workers)
EXIT_CLUSTER = 10
#: ``hpfc identify``: the identification started and was aborted (a stop, a fault, a position
#: that did not settle, an excitation that did not run to its end); the arm was left at zero
#: torque (stop, fault) or holding q0_ref
EXIT_ABORTED = 11
