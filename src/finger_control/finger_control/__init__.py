"""Five-bar finger: kinematics, stiffness synthesis and the compliance controller.

The modules of this package that hold mathematics (kinematics, stiffness,
redundancy, manipulability, estimation, the controller core) import neither
rclpy nor python-can; only the ``*_node`` modules touch ROS.
"""
