"""CiA 402 drives over CANopen (python-can + canopen): the HAL, the CiA 402 state machine and
object dictionary, bus-load arithmetic, the settings from ``hal.canopen``, and emulated drives
for python-can's virtual bus.  May import ``server.hal.base``, ``server.config`` and ``arcsync_core``.
"""
