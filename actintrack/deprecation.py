"""Old names kept for callers outside the package: each warns once per call site and forwards.

See docs/vocabulary.md for the one name of each concept.
"""

from __future__ import annotations

import warnings

__all__ = ["deprecated_method", "deprecated_property", "renamed_keywords"]


def deprecated_method(new_name: str, old_name: str):
    """A method ``old_name`` that warns (DeprecationWarning) and calls ``new_name``.

    Examples
    --------
    >>> class Record:
    ...     def to_dict(self):
    ...         return {"a": 1}
    ...     as_dict = deprecated_method("to_dict", "as_dict")
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     value = Record().as_dict()
    >>> value, [str(w.message) for w in caught]
    ({'a': 1}, ["'as_dict' is deprecated: call 'to_dict'"])
    """

    def method(self, *args, **kwargs):
        warnings.warn(f"{old_name!r} is deprecated: call {new_name!r}", DeprecationWarning, stacklevel=2)
        return getattr(self, new_name)(*args, **kwargs)

    method.__name__ = old_name
    method.__doc__ = f"Deprecated name of :meth:`{new_name}`."
    return method


def deprecated_property(new_name: str, old_name: str) -> property:
    """A read-only attribute ``old_name`` that warns (DeprecationWarning) and returns ``new_name``."""

    def get(self):
        warnings.warn(f"{old_name!r} is deprecated: use {new_name!r}", DeprecationWarning, stacklevel=2)
        return getattr(self, new_name)

    return property(get, doc=f"Deprecated name of ``{new_name}``.")


def renamed_keywords(cls, renamed: dict):
    """Let ``cls(...)`` take the old keyword names in ``renamed`` (old -> new).

    Each old keyword gives a DeprecationWarning; giving both the old and the new
    name is a TypeError (so ``dataclasses.replace`` needs the new name).
    Returns ``cls`` (a class decorator's shape).

    Examples
    --------
    >>> import dataclasses
    >>> @dataclasses.dataclass
    ... class Point:
    ...     x_um: float = 0.0
    >>> _ = renamed_keywords(Point, {"x": "x_um"})
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     point = Point(x=2.0)
    >>> point, [w.category.__name__ for w in caught]
    (Point(x_um=2.0), ['DeprecationWarning'])
    """
    original = cls.__init__

    def __init__(self, *args, **kwargs):
        for old, new in renamed.items():
            if old in kwargs:
                if new in kwargs:
                    raise TypeError(f"{cls.__name__}: give {new!r} only ({old!r} is its deprecated name)")
                warnings.warn(f"{old!r} is deprecated: write {new!r}", DeprecationWarning, stacklevel=2)
                kwargs[new] = kwargs.pop(old)
        original(self, *args, **kwargs)

    __init__.__doc__ = original.__doc__
    __init__.__wrapped__ = original
    cls.__init__ = __init__
    return cls
