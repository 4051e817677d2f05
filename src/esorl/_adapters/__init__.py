"""Adapters to other libraries: Gymnasium, python-control."""
