"""Errors a person can act on."""


class InputError(ValueError):
    """Bad input: names the file, variable or field and what was expected.

    The command-line interface prints the message on one line and exits with
    code 2; library callers can catch it as a :class:`ValueError`.
    """


class DichromaWarning(UserWarning):
    """Input that is valid but likely not what was meant (angles that look like radians).

    The command-line interface prints it as one ``warning:`` line on stderr.
    """
