"""The service around the 1 kHz loop: ``daemon`` (bring-up, the loop on real deadlines,
systemd), ``commands`` (JSON requests and their checks), ``zenoh_io`` (the command server
and telemetry publisher), ``telemetry`` (binary samples), ``sd_notify``, ``recovery``
(fault reset with the bus brought up again), ``fault_dumps``, and the shared-memory
channels between the loop's process and the service process (``shm_ring``,
``shm_mailbox``, ``status_block``, ``loop_channels``; docs/architecture.md, "The two
processes")."""
