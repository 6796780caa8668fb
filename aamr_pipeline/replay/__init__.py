"""`aamr replay`: the robot's loop as the log plays (ingest, model and the controller
online, with the latency of each step)."""
