"""rosbag2-compatible MCAP bags: schemas, metadata.yaml, writer and reader (no rclpy)."""

from twipr_bringup.bag.reader import BagError, BagMessage, BagReader, BagTruncatedWarning
from twipr_bringup.bag.writer import BagWriteError, BagWriter

__all__ = ["BagError", "BagMessage", "BagReader", "BagTruncatedWarning", "BagWriteError",
           "BagWriter"]
