"""Launching the graph: what `twipr_bringup.graph` lists, as processes or composed."""
