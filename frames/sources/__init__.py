"""Readers of recordings (base.py: the Source protocol)."""
