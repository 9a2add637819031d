"""bevmod eval: the paper's metrics, the IPM baseline and speed, written as a report a person reads."""
