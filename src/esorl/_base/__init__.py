"""Foundations: errors, the one validator, the configuration schema, JAX runtime settings,
expressions, small products, checkpoint files.
"""
