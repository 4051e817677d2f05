"""Experiments: the TOML record, assumption checks, learning-rate diagnostics, the preconditioning
remedy.
"""
