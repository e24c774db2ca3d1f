"""ROS 2 adapter: node, conversions, rosbag2-compatible MCAP recording, replay and call tools."""
