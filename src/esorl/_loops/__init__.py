"""Closed loops and what they produce: loop types and interface, the continuous and sampled loops,
plant variants, baselines, results, figures."""
