"""Five-bar finger mock hardware and bag tools.

The plant (closed-chain dynamics, actuators, sensors, wall) is pure Python
and numpy; the bridge emulation speaks the CAN protocol of
``docs/can_protocol.md`` on python-can's virtual bus or a socketcand hub on
127.0.0.1, so the driver cannot tell the simulator from the real finger.
"""
