"""The Intel RealSense depth camera through librealsense."""
