"""The ROS 2 nodes of the graph: thin rclpy wrappers (message -> msg_bridge -> core -> msg_bridge -> publish).

One Node subclass per module, each with a ``main()`` (console scripts in setup.py). Only this subpackage
imports rclpy; the core stays ROS-free (test/test_core_is_ros_free.py).
"""
