"""The one error type of `sfmdepth.data`: bad data on disk (missing, corrupt, inconsistent).

Every message names the offending file (and, for text files, the line), so a user can fix
the data set without reading the code.
"""

from __future__ import annotations

__all__ = ["DataError"]


class DataError(ValueError):
    """Bad input data: a missing or corrupt frame, a malformed split or calibration line, a
    triplet that would cross a drive boundary, a cache that does not match its source."""
