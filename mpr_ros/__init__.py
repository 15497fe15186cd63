"""mpr_ros: Metric Policy Representations for opponent modeling, reproduced on ROS 2 Jazzy."""
