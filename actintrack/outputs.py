"""Output folders that are written whole or not at all, by one run at a time.

A run writes every file into a *staging folder* beside its output folder (on
the same file system, so that renaming is atomic) and, when everything is
written, swaps it in whole: the old folder is renamed aside, the staging folder
renamed into its place, the old one removed. A run that fails or is
interrupted removes its staging folder and leaves the earlier outputs as they
were. Files in the output folder that the run does not own (another movie's
outputs, the input tables of ``persistence``) are carried into the new folder
as hard links, so nothing but the run's own earlier outputs is replaced.

An exclusive lock (``fcntl.flock`` on ``<out>.lock`` beside the folder, removed
when the run ends and released by the system if the process dies) makes a
second run on the same folder refuse at once instead of interleaving.

When the output folder holds the current working directory (``--out .``), or
its parent folder is not writable, the folder cannot be renamed: the lock and
the staging folder then go inside it and the staged entries are moved in one
by one at the end (each move atomic, the set not). See README, "Exit codes and
failures".
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import signal
import socket
import threading
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

from .errors import ActintrackError, os_error_text

__all__ = ["Staging", "staged_output", "begin_output", "output_lock", "owned_by_stem", "OutputLock", "resolve_folder", "check_folder"]

#: Suffix of the lock file beside an output folder (``<out>.lock``).
LOCK_SUFFIX = ".lock"
#: Lock and staging names used inside the folder in the in-place mode.
_INSIDE_LOCK = ".actintrack-out.lock"
_INSIDE_STAGING = ".actintrack-staging-"

# Output folders staged by this process (and thread) right now: a nested run on the same
# folder (process_movie inside compare or persistence) writes into the outer run's staging.
_active: dict[tuple[Path, int], "Staging"] = {}
_active_guard = threading.Lock()


def _key(out: Path) -> tuple[Path, int]:
    return (out, threading.get_ident())


def owned_by_stem(stem: str, suffixes: Iterable[str] = (), names: Iterable[str] = (),
                  prefixes: Iterable[str] = ()) -> Callable[[str], bool]:
    """A predicate: is a name in the output folder one of this run's outputs?

    Parameters
    ----------
    stem : str
        The run's file stem (``movie`` for ``movie_frames.csv``).
    suffixes : iterable of str
        Endings after ``<stem>``: ``_frames.csv``, ``_meta.json`` ...
    names : iterable of str
        Whole names the run owns (``report.html``, ``simulations``).
    prefixes : iterable of str
        Name prefixes the run owns (``movie_compare``).
    """
    suffixes, names, prefixes = tuple(suffixes), frozenset(names), tuple(prefixes)

    def owns(name: str) -> bool:
        if name in names or any(name.startswith(p) for p in prefixes):
            return True
        return name.startswith(stem) and name[len(stem):] in suffixes

    return owns


@contextlib.contextmanager
def _signals_deferred():
    """Hold SIGINT and SIGTERM back for a few renames, then deliver them as usual."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    watched = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.getsignal(s) for s in watched}
    for s in watched:
        signal.signal(s, lambda signum, frame: pending.append(signum))
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        for s in pending[:1]:
            signal.raise_signal(s)


class OutputLock:
    """An exclusive, non-blocking lock on an output folder (``flock`` on a lock file).

    The file holds the holder's host and pid (for the message a second run
    prints) and is removed on release. A lock file left by a killed process
    is not held by anyone (the system releases ``flock`` locks with the
    process) and is simply taken over.
    """

    def __init__(self, path: Path, folder: Path):
        self.path = Path(path)
        self.folder = Path(folder)
        self._fd: int | None = None

    def acquire(self) -> "OutputLock":
        try:
            import fcntl
        except ImportError:  # Windows: no advisory locks, trust the user
            return self
        for _ in range(10):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except PermissionError as exc:
                try:  # another user's lock file: flock works on a read-only descriptor too
                    fd = os.open(self.path, os.O_RDONLY)
                except OSError:
                    raise exc from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                    raise
                holder = _read_holder(self.path)
                raise ActintrackError(
                    f"{self.folder}: another run{holder} is writing into this output folder; wait for it to "
                    f"finish or choose another output folder (lock: {self.path.name})") from None
            # The holder before us may have removed the file after we opened it: then our lock is
            # on a file nobody else will open; start again on the current one.
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                with contextlib.suppress(OSError):  # the holder's name is for messages; a full disk may refuse it
                    os.ftruncate(fd, 0)
                    os.write(fd, f"{socket.gethostname()} {os.getpid()}\n".encode())
                self._fd = fd
                return self
            os.close(fd)
        raise ActintrackError(f"{self.path}: could not take the lock of {self.folder} (it keeps changing)")

    def release(self) -> None:
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.path)  # still held: whoever opens the name next gets a new file
        os.close(self._fd)
        self._fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def _read_holder(path: Path) -> str:
    try:
        host, pid = path.read_text().split()[:2]
    except (OSError, ValueError):
        return ""
    return f" (pid {pid} on {host})"


def resolve_folder(out) -> Path:
    """The absolute, symlink-free path of an output folder (the key of its lock and staging)."""
    out = Path(out).expanduser()
    try:
        return out.resolve()
    except OSError:
        return out.absolute()


def check_folder(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise ActintrackError(f"{out}: is an existing file, not a folder; choose a new or existing folder "
                              "for the outputs")


def _make_parents(folder: Path) -> list[Path]:
    """Create ``folder`` and its missing parents; return those created (deepest last)."""
    missing = []
    p = folder
    while not p.exists():
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    if p.exists() and not p.is_dir():
        raise ActintrackError(f"{p}: is a file, so the output folder {folder} cannot be made below it")
    for q in reversed(missing):
        try:
            q.mkdir()
        except FileExistsError:
            pass
        except OSError as exc:
            raise ActintrackError(f"{q}: cannot create the output folder ({exc.strerror}); choose a folder "
                                  "you can write to") from None
    return list(reversed(missing))


def _contains_cwd(out: Path) -> bool:
    try:
        cwd = Path.cwd().resolve()
    except OSError:
        return False
    return cwd == out or out in cwd.parents


def _link_tree(source: Path, target: Path) -> None:
    """Hard-link (or, across file systems, copy) ``source`` to ``target``, recursively."""
    if source.is_symlink():
        os.symlink(os.readlink(source), target)
    elif source.is_dir():
        target.mkdir()
        shutil.copystat(source, target)
        for child in source.iterdir():
            _link_tree(child, target / child.name)
    else:
        try:
            os.link(source, target)
        except OSError:
            shutil.copy2(source, target)


@dataclass
class Staging:
    """The staging folder of one run: write into :attr:`path`, then :meth:`commit` or :meth:`abort`.

    Attributes
    ----------
    out : Path
        The output folder the files end up in (absolute).
    path : Path
        Where the run writes now.
    owns : callable
        ``owns(name) -> bool`` for the names in ``out`` that are this run's
        outputs (replaced or removed by the swap); every other entry is kept.
    """

    out: Path
    path: Path
    owns: Callable[[str], bool]
    in_place: bool = False
    nested: bool = False
    _lock: OutputLock | None = None
    _made: list = field(default_factory=list)
    _done: bool = False

    def final(self, path) -> Path:
        """Where a file written at ``path`` (inside :attr:`path`) will be after the commit."""
        path = Path(path)
        try:
            return self.out / path.relative_to(self.path)
        except ValueError:
            return path

    def final_paths(self, paths: dict) -> dict:
        """:meth:`final` of every value of a ``{name: path}`` dict."""
        return {k: self.final(v) for k, v in paths.items()}

    def commit(self) -> None:
        """Swap the staged outputs in (a no-op for a nested run: the outer run commits)."""
        if self.nested or self._done:
            return
        try:
            raise_if_stopped()  # a signal whose exception something swallowed: publish nothing
            if self.in_place:
                self._move_in()
            else:
                self._swap()
        except BaseException:
            self.abort()
            raise
        self._done = True
        self._finish()

    def abort(self) -> None:
        """Remove the staging folder; the output folder stays as it was."""
        if self.nested or self._done:
            return
        self._done = True
        shutil.rmtree(self.path, ignore_errors=True)
        for folder in reversed(self._made):  # parents this run made, if still empty
            with contextlib.suppress(OSError):
                folder.rmdir()
        self._finish()

    def _finish(self) -> None:
        with _active_guard:
            _active.pop(_key(self.out), None)
        if self._lock is not None:
            self._lock.release()

    def _swap(self) -> None:
        out = self.out
        if out.exists():
            staged = {p.name for p in self.path.iterdir()}
            for entry in out.iterdir():
                if entry.name not in staged and not self.owns(entry.name):
                    _link_tree(entry, self.path / entry.name)
            shutil.copymode(out, self.path)
            old = out.parent / f".{out.name}.old-{os.getpid()}-{uuid.uuid4().hex[:8]}"
            with _signals_deferred():
                os.rename(out, old)
                try:
                    os.rename(self.path, out)
                except BaseException:
                    os.rename(old, out)
                    raise
                shutil.rmtree(old, ignore_errors=True)
        else:
            with _signals_deferred():
                os.rename(self.path, out)

    def _move_in(self) -> None:
        out = self.out
        staged = {p.name for p in self.path.iterdir()}
        with _signals_deferred():
            for entry in out.iterdir():
                if entry.name != self.path.name and entry.name != _INSIDE_LOCK and entry.name not in staged \
                        and self.owns(entry.name):
                    _remove(entry)
            for name in sorted(staged):
                target = out / name
                if target.is_dir() and not target.is_symlink():
                    _remove(target)
                os.replace(self.path / name, target)
            shutil.rmtree(self.path, ignore_errors=True)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink()


def _unwritable(out: Path, exc: OSError) -> ActintrackError:
    what, advice = os_error_text(exc)
    where = f" ({exc.filename})" if exc.filename and Path(exc.filename) != out else ""
    return ActintrackError(f"{out}: cannot write the output folder: {what}{where}; {advice}", parameter="out")


def _clean_leftovers(out: Path) -> None:
    """Staging and set-aside folders of killed runs on ``out`` (called holding its lock)."""
    parent = out.parent
    olds = sorted(parent.glob(f".{out.name}.old-*"), key=lambda p: p.stat().st_mtime)
    if olds and not out.exists():
        # Killed between the two renames of a swap: the set-aside folder is the last complete one.
        os.rename(olds.pop(), out)
    for leftover in [*olds, *parent.glob(f".{out.name}.staging-*")]:
        shutil.rmtree(leftover, ignore_errors=True)
    if out.is_dir():
        for leftover in out.glob(f"{_INSIDE_STAGING}*"):
            shutil.rmtree(leftover, ignore_errors=True)


def begin_output(out, owns: Callable[[str], bool]) -> Staging:
    """Lock ``out`` and open a staging folder for it; call :meth:`Staging.commit` or :meth:`Staging.abort`.

    Parameters
    ----------
    out : path-like
        The output folder (made on commit if it does not exist).
    owns : callable
        ``owns(name) -> bool``: the names in ``out`` this run replaces (see
        :func:`owned_by_stem`).

    Raises
    ------
    ActintrackError
        ``out`` is a file, cannot be made, or another run holds its lock.
    """
    out = resolve_folder(out)
    with _active_guard:
        outer = _active.get(_key(out))
    if outer is not None:
        return Staging(out=out, path=outer.path, owns=owns, in_place=outer.in_place, nested=True)
    check_folder(out)
    made = _make_parents(out.parent)
    # The folder cannot be renamed under a shell that stands in it: then the files are moved in.
    in_place = _contains_cwd(out)
    lock = None
    path = None
    try:
        # Beside the folder whenever its parent can be written, whatever the mode, so that every run
        # on the folder meets the same lock.
        lock = OutputLock(out.parent / f"{out.name}{LOCK_SUFFIX}", out).acquire()
    except OSError as exc:
        if exc.errno not in (errno.EACCES, errno.EPERM, errno.EROFS) or not out.is_dir():
            raise _unwritable(out, exc) from None
        in_place = True  # the parent folder is not writable, the folder may be: work inside it
    try:
        if in_place:
            made += _make_parents(out)
            if lock is None:
                lock = OutputLock(out / _INSIDE_LOCK, out).acquire()
        _clean_leftovers(out)
        if in_place:
            path = out / f"{_INSIDE_STAGING}{os.getpid()}-{uuid.uuid4().hex[:8]}"
        else:
            path = out.parent / f".{out.name}.staging-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        path.mkdir()
        staging = Staging(out=out, path=path, owns=owns, in_place=in_place, _lock=lock, _made=made)
        with _active_guard:
            _active[_key(out)] = staging
    except BaseException as exc:
        # Also a signal that lands between the mkdir and the return: nobody else holds the folder yet.
        if path is not None:
            shutil.rmtree(path, ignore_errors=True)
        with _active_guard:
            _active.pop(_key(out), None)
        if lock is not None:
            lock.release()
        for folder in reversed(made):
            with contextlib.suppress(OSError):
                folder.rmdir()
        if isinstance(exc, OSError):
            raise _unwritable(out, exc) from None
        raise
    return staging


#: The signal (SIGINT, SIGTERM) the command line received, if any. Its handler raises, but an
#: exception raised inside an import or a library's broad ``except`` can be swallowed, and the
#: run would then go on to publish its outputs; :meth:`Staging.commit` refuses instead.
stop_requested: int | None = None


def note_stop(signum: int) -> None:
    """Record that the command line received ``signum`` (its handlers call this before raising)."""
    global stop_requested
    stop_requested = signum


def clear_stop() -> None:
    """Forget a recorded signal (the command line does, when a run starts and when it ends)."""
    global stop_requested
    stop_requested = None


def raise_if_stopped() -> None:
    """Raise ``KeyboardInterrupt`` / :class:`~actintrack.errors.Terminated` for a recorded signal."""
    if stop_requested is None:
        return
    if stop_requested == signal.SIGINT:
        raise KeyboardInterrupt
    from .errors import Terminated

    raise Terminated(stop_requested)


def abort_all() -> None:
    """Abort every staging folder this process still has open (the command line's last resort).

    A signal can land after :func:`begin_output` returns and before the caller's
    ``try`` starts; the command line calls this when a subcommand fails, so that
    such a staging folder is removed too.
    """
    with _active_guard:
        open_now = [s for s in _active.values() if isinstance(s, Staging)]
    for staging in open_now:
        staging.abort()


@contextlib.contextmanager
def staged_output(out, owns: Callable[[str], bool]):
    """``with staged_output(out, owns) as staging:`` write into ``staging.path``; committed on success.

    Any exception (and SIGINT, and SIGTERM where the command line turns it
    into an exception) removes the staging folder and leaves ``out`` as it
    was; see :func:`begin_output`.
    """
    staging = begin_output(out, owns)
    try:
        yield staging
    except BaseException:
        staging.abort()
        raise
    staging.commit()


@contextlib.contextmanager
def output_lock(out):
    """Hold the lock of an output folder without staging (``sweep``, ``batch``: resumable in place).

    Creates ``out``'s parent folders; the folder itself is left to the caller.
    A nested call on a folder this thread is staging or locking is a no-op.
    """
    out = resolve_folder(out)
    with _active_guard:
        if _key(out) in _active:
            yield out
            return
    check_folder(out)
    _make_parents(out.parent)
    with OutputLock(out.parent / f"{out.name}{LOCK_SUFFIX}", out):
        marker = Staging(out=out, path=out, owns=lambda name: False, nested=True)
        with _active_guard:
            _active[_key(out)] = marker
        try:
            yield out
        finally:
            with _active_guard:
                _active.pop(_key(out), None)
