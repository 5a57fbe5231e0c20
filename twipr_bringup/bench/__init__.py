"""`twipr-bench`: speed figures of the graph, the runner and the skeleton limit, in one run."""
