"""Driving the live node graph from one process: `GraphSession` (start twipr-bringup, the
goal, push and reset clients, stop), the demo, and `twipr-scenario` (its --graph runs)."""
