"""The robot made visible: URDF, /tf, markers, the live Foxglove bridge (docs/visualization.md)."""
