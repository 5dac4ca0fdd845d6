"""The one error type the command line turns into a one-line message and exit status 2."""


class UsageError(ValueError):
    """A request that cannot be carried out as given: bad argument, file or value."""
