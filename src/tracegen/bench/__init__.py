"""Trace metrics and benchmark programs."""
