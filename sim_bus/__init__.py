"""Plant models for closing the loop without hardware.

* :mod:`sim_bus.rigid_arm`: the in-process numpy nominal plant (no bus).
* The PyBullet emulator answering as CiA 402 drives and a load cell on a CAN bus comes
  with the driver layer.
"""
