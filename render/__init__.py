"""Mitsuba 3 view of the scene: rolling-shutter frames rendered from scenes/ configs.

Dr.Jit and Mitsuba stay inside this package; numpy arrays cross its boundary.
"""
