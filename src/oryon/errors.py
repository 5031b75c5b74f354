"""The one exception type that the CLI turns into a one-line message and exit code 2."""


class OryonInputError(ValueError):
    """Bad user input: wrong shapes, malformed files, invalid intrinsics or depth."""


class OryonWarning(UserWarning):
    """Input that is accepted but probably wrong (depth in an odd unit, intrinsics for another size);
    the CLI prints it as one line."""


def warn(message: str) -> None:
    """Tell the user about suspicious input without stopping (one line on stderr from the CLI)."""
    import warnings

    warnings.warn(message, OryonWarning, stacklevel=2)
