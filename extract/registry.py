"""The extractor protocol and the one registry of methods.

The CLI, the experiments and the benchmarks all obtain methods here::

    from .registry import get_method, METHODS
    method = get_method("simple", offset_dn=4)
    det = method.extract(windows, origins, ctx)

A method is a class with a ``Config`` frozen dataclass (its parameters), a
``name`` and ``extract(windows, origins, ctx) -> detections``:

windows : (n, N, N) array
    Window pixels, grey levels (uint16) or float, indexed [k, y, x].
origins : (n, 2) int array
    Frame coordinates (x0, y0) of each window's pixel [0, 0].
ctx : extract.context.FrameContext

The result is a structured array of :data:`extract.detections.DETECTION_DTYPE`,
one row per window.  Built-in methods are imported lazily on first use.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from ..core.errors import StarsmearError

__all__ = ["Extractor", "METHODS", "get_method", "register", "method_names"]


@runtime_checkable
class Extractor(Protocol):
    """A star-spot extractor working on a batch of tracking windows."""

    name: str
    config: object

    def extract(self, windows: np.ndarray, origins: np.ndarray, ctx) -> np.ndarray:
        ...


_BUILTIN: dict[str, tuple[str, str]] = {
    "traditional": ("starsmear.extract.traditional", "TraditionalExtractor"),
    "simple": ("starsmear.extract.correlation", "SimpleTemplateExtractor"),
    "complex": ("starsmear.extract.correlation", "ComplexTemplateExtractor"),
    "streak": ("starsmear.extract.streak", "StreakExtractor"),
    "mlfit": ("starsmear.extract.mlfit", "MLFitExtractor"),
    "traditional_partial": ("starsmear.extract.traditional", "PartialTraditionalExtractor"),
}
_REGISTERED: dict[str, type] = {}


def register(name: str, cls: type) -> type:
    """Register an extractor class under ``name`` (usable as a decorator helper).

    ``cls`` must have a ``Config`` dataclass and accept ``config=`` in its
    constructor.  Re-registering a built-in name is an error.
    """
    if not isinstance(name, str) or not name.isidentifier():
        raise StarsmearError(f"method name must be an identifier, got {name!r}")
    if name in _BUILTIN or name in _REGISTERED:
        raise StarsmearError(f"method {name!r} is already registered")
    if not dataclasses.is_dataclass(getattr(cls, "Config", None)):
        raise StarsmearError(f"method {name!r}: class needs a Config dataclass")
    _REGISTERED[name] = cls
    return cls


def method_names() -> tuple[str, ...]:
    """All method names, built-ins first."""
    return tuple(_BUILTIN) + tuple(_REGISTERED)


class _Names(Sequence):
    """A live, read-only view of the registered names."""

    def __getitem__(self, i):
        return method_names()[i]

    def __len__(self) -> int:
        return len(method_names())

    def __repr__(self) -> str:
        return repr(method_names())


#: names of all methods (live view: includes later registrations)
METHODS: Sequence[str] = _Names()


def _lookup(name: str) -> type:
    if name in _REGISTERED:
        return _REGISTERED[name]
    if name in _BUILTIN:
        module, attr = _BUILTIN[name]
        return getattr(importlib.import_module(module), attr)
    close = difflib.get_close_matches(str(name), method_names(), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise StarsmearError(f"unknown method {name!r}{hint}; choose from {', '.join(method_names())}")


def get_method(name: str, config=None, **params) -> Extractor:
    """An extractor instance.

    Parameters
    ----------
    name : str
        One of :data:`METHODS`.
    config : the method's ``Config`` or None
        Full configuration; ``None`` means the defaults.
    **params
        Field overrides applied with ``dataclasses.replace``.

    Raises
    ------
    StarsmearError
        Unknown method or parameter.
    """
    cls = _lookup(name)
    cfg = cls.Config() if config is None else config
    if params:
        names = {f.name for f in dataclasses.fields(cfg)}
        for key in params:
            if key not in names:
                close = difflib.get_close_matches(key, sorted(names), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise StarsmearError(f"method {name!r}: unknown parameter {key!r}{hint}")
        cfg = dataclasses.replace(cfg, **params)
    return cls(config=cfg)
