"""Renderer-free description of the tail-light scene: camera, shutter, lamps, vehicles, tracks.

Coordinate frames and units are defined once, in :mod:`scenes.coordinates`. Everything here is
plain numpy and dataclasses; Mitsuba is only one view of it (see :mod:`render`).
"""
