"""The one exception type that means "the user's input is wrong".

The CLI turns it into a single message on stderr and exit code 2. Library code raises it (or a
subclass) with a message that names the file, field, line or sample at fault.
"""

__all__ = ["InputError"]


class InputError(ValueError):
    """Bad user input: a study file, a telemetry CSV, a CLI argument or impossible limits."""
