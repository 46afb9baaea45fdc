"""What the program says to ROS 2 tools: the topics and message types, the messages built from the loop's data,
the robot's URDF and frames, and the live view."""
