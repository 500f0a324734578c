"""Five-bar finger hardware drivers: the actuator driver and the F/T sensor reader.

:mod:`finger_driver.protocol` is the pure codec of the CAN/VME bridge protocol
(``docs/can_protocol.md``); the ``*_node`` modules are the rclpy nodes.
"""
