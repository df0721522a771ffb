"""The one exception type that means "the user's input is wrong".

The CLI turns it into a single message on stderr and exit code 2. Library code raises it (or a
subclass) with a message that names the file, field, line or sample at fault.
"""

__all__ = ["InputError", "shown"]


class InputError(ValueError):
    """Bad user input: a study file, a telemetry CSV, a CLI argument or impossible limits."""


def shown(value, limit: int = 60) -> str:
    """``repr(value)`` for a message, shortened to about ``limit`` characters (one line, whatever
    the value: a study key's value, a CSV cell), with the length of what was cut (a string's own)."""
    text = repr(value)
    size = len(value) if isinstance(value, str) else len(text)
    return text if len(text) <= limit else f"{text[:limit]}... ({size} characters)"
