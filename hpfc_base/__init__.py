"""What every layer shares, and nothing else: the YAML schema (checked fields, errors
that name the value and the accepted range), the config directory, the arm's description
(``robot.yaml``), its kinematics, and the process-group helper the tools and the tests
start processes with (``process_group``).

The project's packages depend one way only::

    hpfc_base  ◄──  drivers  ◄──  sim_bus  ◄──  hpfc_hil
        ▲              ▲                          │
        └──────────────┴──────────────────────────┘

``hpfc_base`` imports none of them, ``drivers`` (frames, units, bring-up) only
``hpfc_base``, ``sim_bus`` (the emulator) ``drivers`` and ``hpfc_base``, and ``hpfc_hil``
(control, the loop, the service, the CLI) any of them. ``tests/project/test_layers.py`` keeps it so.
"""
