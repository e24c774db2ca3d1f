"""Moved to biped_planner.bags.rosbag (the bag format is shared by ros, sim and analysis); kept for callers."""

from __future__ import annotations

from ..bags.rosbag import BagError, BagMessage, QosSpec, RecordedMessage, TopicSpec, mcap_path, read_bag, write_bag

__all__ = ["BagError", "BagMessage", "QosSpec", "RecordedMessage", "TopicSpec", "mcap_path", "read_bag", "write_bag"]
