"""Errors that carry a message meant for the user, never a traceback."""


class RebartieError(Exception):
    """Base of every error rebartie reports to a user as a clear message."""


class ScanError(RebartieError):
    """A scan file is missing, malformed, or holds unusable points."""


class CodecError(RebartieError):
    """A wire message is malformed, of the wrong kind, or of another schema version."""
