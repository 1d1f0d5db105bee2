"""ROS-free occupancy mapping core: the voxel grid, depth fusion, metrics and map files.

Nothing in this package imports rclpy or a message type; the mapping node wraps it.
"""
