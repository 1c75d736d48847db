"""Evaluation against simulated ground truth: what the robot should have seen, and how well."""
