"""A study: its config and the runs it consists of."""
