"""Evaluation outputs: metrics, the Table I report, plots, ROS 2 bags and TUM trajectories."""
