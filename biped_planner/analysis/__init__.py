"""Offline tools: reports and studies from bags, the benchmark. They use the core and the ROS adapters;
neither imports anything from here (no import cycle)."""
