"""rosbag2 MCAP bags, shared by the node (ros), the simulation (sim) and the offline tools (analysis).

    rosbag.py     the format: write_bag (atomic, as `ros2 bag record -s mcap`), read_bag (CRCs validated)
    msgdefs.py    ros2msg schema texts and type hashes from the installed .msg files; decode a recorded message
    streams.py    the per-sample /joint_states and base-pose messages, the topics and their recorded QoS
    contents.py   a plan bag or a walk bag decoded (BagData, WalkBagData)
It imports core, mcap, yaml, rclpy.serialization and the message packages, never a node (docs/architecture.md).
"""
