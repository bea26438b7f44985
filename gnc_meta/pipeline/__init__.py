"""Work on rows: the stages each command runs (stages), the plan of `reproduce` (plan), and its
execution on Ray (cluster)."""
