"""The package's one error type."""

from __future__ import annotations


class ProtocolError(ValueError):
    """A value that must not go on the bus (NaN, infinity, invalid state), or an invalid protocol setup.

    Receivers never raise it for a received frame: bad frames are counted and dropped.
    """
