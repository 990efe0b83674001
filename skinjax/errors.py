"""One error type for bad input: it names the offending field and prints as one line."""
from __future__ import annotations


class InputError(ValueError):
    def __init__(self, field: str, message: str):
        self.field = field
        self.reason = message
        super().__init__(f"{field}: {message}")

    def __reduce__(self):  # pickled by a worker process, re-raised in the caller
        return type(self), (self.field, self.reason)
