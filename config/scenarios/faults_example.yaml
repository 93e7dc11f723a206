# yaml-language-server: $schema=../schema/emulator_scenario.schema.json
# Example fault-injection scenario for the emulator (`hpfc sim --scenario ...`).
# Cycles are SYNC counts (1 ms each); push times are simulated seconds.
faults:
  seed: 7
  drop: [{node: 2, start: 1000, stop: 1005}]          # five lost TPDOs of drive 2
  delay: [{node: 3, cycles: 1}]                        # drive 3's TPDOs one cycle late
  drive_faults: [{node: 1, at: 6000, cause_cycles: 500}]
  freeze_load_cell: [{start: 4000, stop: 4050}]
pushes:
  - {link: 2, start: 4.0, stop: 5.0, force: [0.0, 20.0], at: 0.5, ramp: 0.2}
