"""ROS 2 bags: the loop-side recorder, the writer, trial info, reading and recovery, reports and video."""
