"""Compare a model with measurements, find the missing effect (see docs/diagnose.md)."""
