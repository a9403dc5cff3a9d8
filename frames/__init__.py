"""The dataset layout on disk: EXR frames, sensor logs, ground truth (docs/dataset-layout.md).

This package is the only place that knows file names, columns and header attributes; render/
writes through it and estimate/ reads through it. It never imports Mitsuba.
"""
