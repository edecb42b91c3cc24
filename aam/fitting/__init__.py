"""AAM fitters."""
