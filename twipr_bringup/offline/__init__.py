"""The ROS-free simulator: the nodes' cores in one loop, its metrics, batches and speed."""
