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


class ActintrackError(Exception):
    """A problem with the user's input: reported as one line, exit code 2.

    Raise it with a message that names the file (or option) and the problem,
    for example ``ActintrackError("movie.tif: not a TIFF file")``.
    """

    exit_code = 2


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
