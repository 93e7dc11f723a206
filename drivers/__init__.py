"""Driver layer: python-can bus, CiA 402 drives, load cell, ``ArmIO``.

Empty until the CAN driver layer lands; the package exists so that the layout is fixed.
"""
