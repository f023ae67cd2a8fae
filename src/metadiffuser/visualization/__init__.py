"""Figures and videos of a trained run: what the planner plans, where it goes, what z encodes."""
