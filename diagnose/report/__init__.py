"""The diagnose report, drawn from a diagnosis: figures.py (static PNGs and the interactive
figures), crops.py (the frames around the lamps), page.py (the HTML page and what it embeds).
``v2v report DIR`` (v2v/redraw.py) redraws it from DIR/diagnosis.json and the dataset it names.
(crops, not frames: a module frames here would read like the frames package it imports.)
"""
