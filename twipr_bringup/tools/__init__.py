"""Operator tools: send a goal, run the demo, print the graph's health, document the parameters."""
