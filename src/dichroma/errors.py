"""Errors a person can act on."""


class InputError(ValueError):
    """Bad input: names the file, variable or field and what was expected.

    The command-line interface prints the message on one line and exits with
    code 2; library callers can catch it as a :class:`ValueError`.
    """


class NotFiniteError(InputError):
    """A variable holds NaN or inf; ``where`` maps each dim to the first such sample's position."""

    def __init__(self, variable, where, source=None):
        self.variable, self.where, self.source = variable, dict(where), source
        at = ", ".join(f"{dim}={int(i)}" for dim, i in self.where.items())
        super().__init__(f"{source + ': ' if source else ''}'{variable}' must be finite; found NaN or inf at {at}")

    def within(self, dim=None, offset=0, source=None):
        """The same error in the whole of which this was the part from ``offset`` along
        ``dim``, in the file ``source`` (the one named before if ``None``)."""
        where = {d: i + offset if d == dim else i for d, i in self.where.items()}
        return NotFiniteError(self.variable, where, source or self.source)
