"""The service around the 1 kHz loop: ``daemon`` (bring-up, the loop on real deadlines,
systemd), ``commands`` (JSON requests and their checks), ``zenoh_io`` (the command server
and telemetry publisher), ``telemetry`` (binary samples), ``sd_notify``, ``recovery``
(fault reset with the bus brought up again), ``fault_dumps``, and the shared-memory
channels for the loop's own process (``shm_ring``, ``shm_mailbox``; issue 13: the split
into two processes is not built yet)."""
