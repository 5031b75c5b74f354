"""The one exception type that the CLI turns into a one-line message and exit code 2."""


class OryonInputError(ValueError):
    """Bad user input: wrong shapes, malformed files, invalid intrinsics or depth."""


class OryonInternalError(RuntimeError):
    """A broken invariant inside Oryon (a bug), not a problem with the user's input: the CLI does not
    turn it into "bad input, exit 2" but lets it surface with its traceback."""


class OryonWarning(UserWarning):
    """Input that is accepted but probably wrong (depth in an odd unit, intrinsics for another size);
    the CLI prints it as one line."""


def warn(message: str) -> None:
    """Tell the user about suspicious input without stopping (one line on stderr from the CLI)."""
    import warnings

    warnings.warn(message, OryonWarning, stacklevel=2)
