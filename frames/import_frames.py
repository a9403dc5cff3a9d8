"""``v2v import-frames --images DIR --camera camera.json --logs logs.csv --out DATASET``: the
older spelling of ``v2v import DIR`` for a folder of images (frames/import_cli.py)."""

from __future__ import annotations

from .import_cli import main_import_frames as main

__all__ = ["main"]
