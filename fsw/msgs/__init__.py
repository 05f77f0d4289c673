"""Message vocabulary shared by the framework, the flight components and the simulated hardware.

Like a ROS `*_msgs` package: interface definitions only, no behaviour, so every layer may import them.
"""
