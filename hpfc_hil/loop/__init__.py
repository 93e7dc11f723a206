"""The 1 kHz loop and what it runs on: ``control_loop`` (one cycle: read, supervise,
control, write; the between-cycles work), ``supervisor`` (modes, requests, fault
detection, the torque gate), ``trace`` (the per-cycle record) and ``lockstep`` (the loop
driven cycle by cycle against an emulated arm over the bus)."""
