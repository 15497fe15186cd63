"""The ROS 2 side: the nodes of the graph, thin rclpy wrappers (message -> msg_bridge -> core -> msg_bridge ->
publish), and the launcher that starts them.

One Node subclass per node module, each with a ``main()`` (console scripts in setup.py); beside them what
they share (common: parameters, counters, the main loop; graph: the graph's names), offline training from
bags (bag_training: msg_bridge.bag joined to the core, no node) and the launcher (launch: mpr_graph), which
imports the nodes and which nothing imports. Of mpr_ros only this subpackage imports rclpy; the core stays
ROS-free (test/test_core_is_ros_free.py, test/test_layers.py).
"""
