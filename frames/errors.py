class DatasetError(ValueError):
    """A dataset file is missing, unreadable or inconsistent; the message names file and field."""
