"""Closed loops and what they produce: loop types, continuous and sampled loops, baselines,
results, figures.
"""
