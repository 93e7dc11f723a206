"""The service around the 1 kHz loop (issue 13's layout, being built): the shared-memory
channels between the loop's process and its sibling (``shm_ring``, ``shm_mailbox``).
The daemon, commands, Zenoh I/O, telemetry, sd_notify and recovery modules move here
next; until then they are in :mod:`hpfc_hil`."""
