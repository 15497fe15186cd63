"""msg_bridge: the one place that knows ROS message layouts and the bag format.

numpy <-> ROS 2 messages (standard common_interfaces types only), the rosbag2-layout MCAP writer and
reader, and MCAP schemas built from the installed .msg files. Nodes call it at their edges; the core
(mpr_ros minus mpr_ros.nodes) never imports it. Filled in by the graph and bag issues.
"""
