"""Compare a model (camera + vehicles + effects) with measured frames; rank missing effects."""
