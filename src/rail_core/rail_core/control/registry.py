"""Registry of controller design methods for ``rail design`` / ``rail tune``.

A design method is a function ``design(options: dict, rate_hz: float) -> Controller`` that
uses measured signals only (the eight outputs of thesis eq. 4.2, plus the track preview
channel where the method says so), registered under a name with :func:`register`.
Methods marked ``bound=True`` are not realisable (e.g. perfect feed-forward, Section 9.3.3)
and are labelled so wherever they are reported.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

__all__ = ['DesignMethod', 'register', 'get_method', 'method_names']


@dataclass(frozen=True)
class DesignMethod:
    name: str
    design: Callable
    description: str
    bound: bool = False


_REGISTRY: dict[str, DesignMethod] = {}


def register(name: str, description: str, bound: bool = False):
    def deco(fn):
        _REGISTRY[name] = DesignMethod(name, fn, description, bound)
        return fn
    return deco


def _load_all() -> None:
    # modules that register methods on import
    import importlib
    for mod in ('control.skyhook', 'control.lq', 'control.h2', 'control.preview'):
        try:
            importlib.import_module(f'rail_core.{mod}')
        except ModuleNotFoundError as exc:
            if exc.name != f'rail_core.{mod}':
                raise


def get_method(name: str) -> DesignMethod:
    _load_all()
    if name not in _REGISTRY:
        raise KeyError(f'unknown design method {name!r}; known: {sorted(_REGISTRY)}')
    return _REGISTRY[name]


def method_names() -> list[str]:
    _load_all()
    return sorted(_REGISTRY)
