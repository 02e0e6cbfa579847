"""The one exception type for user mistakes; the CLI turns it into ``sdfnet: error: ...``, exit 2."""


class SdfnetError(Exception):
    """A problem with the user's input (file, flag value, data), reported as one line."""
