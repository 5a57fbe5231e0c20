"""The graph's rosbag2 side (rclpy): recorder and player nodes, bag info."""
