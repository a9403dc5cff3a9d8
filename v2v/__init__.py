"""v2v: the rolling-shutter V2V positioning pipeline from Python (v2v.api), with tidy tables
(estimate.tables, diagnose.tables). Importing it is cheap: each function imports its stage
when called."""

from .api import (
    Diagnosis,
    Evaluation,
    diagnose,
    evaluate,
    ladder,
    open_dataset,
    parameters,
    read_frame,
    render_dataset,
    report,
    show,
)

__all__ = [
    "render_dataset",
    "open_dataset",
    "read_frame",
    "evaluate",
    "diagnose",
    "ladder",
    "report",
    "parameters",
    "show",
    "Evaluation",
    "Diagnosis",
]
