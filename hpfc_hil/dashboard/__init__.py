"""The live dashboard: Zenoh telemetry → Rerun, and recordings → ``.rrd``.

Rerun is imported only here and only by ``hpfc dashboard``: never in the control process.

* :mod:`.layout` — entity paths and the blueprint (what a view shows, where);
* :mod:`.columns` — a batch of telemetry rows → one ``send_columns`` call per entity;
* :mod:`.bridge` — Zenoh subscriber → batches → Rerun, with counters at both ends;
* :mod:`.sinks` — where the recording goes: native viewer, a running viewer, the web
  viewer served on 127.0.0.1 by the ``rerun`` command, or a ``.rrd`` file;
* :mod:`.offline` — a reproduction CSV or a raw telemetry file → ``.rrd``.
"""
