"""Errors that the command line reports as a single line, each kind with its exit code.

========================  =====  ==============================================
class                     exit   meaning
========================  =====  ==============================================
:class:`ActintrackError`  2      bad input, bad option, unusable output folder
:class:`NumericalError`   3      a computation failed (e.g. a simulation blew up)
:class:`Terminated`       143    SIGTERM (the command line raises it)
``KeyboardInterrupt``     130    SIGINT / Ctrl-C
========================  =====  ==============================================
"""

from __future__ import annotations

import errno as _errno


class ActintrackError(Exception):
    """A problem with the user's input: reported as one line, exit code 2.

    Raise it with a message that names the file (or parameter) and the problem,
    for example ``ActintrackError("movie.tif: not a TIFF file")``. A library
    function names its Python parameter (``viscosity_pa_s``) and passes it as
    ``parameter``; the command line then shows the option's flag instead
    (``--viscosity``, :func:`actintrack.commands._options.as_flags`).

    Examples
    --------
    >>> err = ActintrackError("viscosity_pa_s -1: must be a positive number", parameter="viscosity_pa_s")
    >>> err.parameter, err.exit_code
    ('viscosity_pa_s', 2)
    """

    exit_code = 2

    def __init__(self, *args, parameter: str | None = None):
        super().__init__(*args)
        #: The Python parameter the message names first (None: a file, a table, ...).
        self.parameter = parameter


class NumericalError(Exception):
    """A numerical failure on valid input (non-finite state, a diverging step): one line, exit code 3.

    Not a bad input: the same options may work with a smaller time step or
    another seed, and the message says what to change.
    """

    exit_code = 3


class Terminated(BaseException):
    """The process received SIGTERM; raised by the command line's handler so that cleanup runs.

    A ``BaseException`` like ``KeyboardInterrupt``, so that ``except Exception``
    blocks (a task's retry loop, say) do not swallow it.
    """

    exit_code = 143


# What an OSError means to a user, and what to do about it (the command line's one line).
_OS_ERRORS = {
    _errno.ENOSPC: ("no space left on the device (disk full)", "free some space or choose another output folder (out)"),
    _errno.EDQUOT: ("disk quota exceeded (disk full for you)", "free some space or choose another output folder (out)"),
    _errno.EACCES: ("permission denied", "choose a folder you can write to (out) or check the file's permissions"),
    _errno.EPERM: ("operation not permitted", "choose a folder you can write to (out)"),
    _errno.EROFS: ("read-only file system", "choose a writable folder (out)"),
    _errno.ENOENT: ("no such file or folder", "check the path"),
    _errno.EEXIST: ("already exists", "choose another output folder (out)"),
    _errno.ENOTDIR: ("a part of the path is a file, not a folder", "check the path (out names a folder)"),
    _errno.EISDIR: ("is a folder, expected a file", "give the file's path"),
    _errno.ENAMETOOLONG: ("file name too long", "choose a shorter path"),
}


def os_error_text(exc: OSError) -> tuple[str, str]:
    """``(what happened, what to do)`` for an ``OSError``, in words a user acts on.

    The advice names the output folder's parameter ``out``; the command line
    shows it as ``--out`` (:func:`actintrack.commands._options.as_flags`).
    """
    return _OS_ERRORS.get(exc.errno, (exc.strerror or str(exc), "check the path and the output folder (out)"))
