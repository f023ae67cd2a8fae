"""Baselines that share MetaDiffuser's data, context model and meta-test loop."""
