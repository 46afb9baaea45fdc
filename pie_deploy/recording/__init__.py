"""ROS 2 bags: topics and messages, the writer, reading and recovery, reports and video."""
