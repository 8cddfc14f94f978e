"""The one base of every user error: a request or a file the package refuses.

``str(error)`` is the message, one line that names the file, element or flag at fault;
the command line prints it as ``qoselm-mj: error: ...`` and exits with status 2, with no
traceback (``cli.main`` catches this class, so a new error class needs no list there).
Each subclass also derives from the built-in class that says what kind of refusal it is
(ValueError for bad input, OSError for an unwritable output, RuntimeError for what this
machine cannot do), so ``except ValueError`` and the like keep catching it.

Errors that the package raises and catches itself (a numerical breakdown it recovers
from, a sweep's failed tasks it reports) are not user errors and do not derive from it.
"""

from __future__ import annotations


class QoselmError(Exception):
    """A user error: its message is the one line the command line prints (exit 2)."""


__all__ = ["QoselmError"]
