"""Vehicle parameter file: every value with its unit and its source.

The default file is ``rail_core/data/vehicle_default.toml``; a user file has the same layout
and may define only the values it changes (it is merged over the defaults).
"""
from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

__all__ = ['Parameter', 'ParameterSet', 'ParameterError', 'load_parameters', 'DEFAULT_FILE']

DEFAULT_FILE = 'vehicle_default.toml'


class ParameterError(ValueError):
    """A parameter file is missing, malformed, or a value is out of its physical range."""


@dataclass(frozen=True)
class Parameter:
    value: Any
    unit: str
    source: str


class ParameterSet:
    """Nested parameters, accessed as ``p['car_body.mass']`` (value) or ``p.info(key)``."""

    def __init__(self, tree: Mapping[str, Any], origin: str):
        self._tree = dict(tree)
        self.origin = origin

    def _node(self, key: str) -> Any:
        node: Any = self._tree
        for part in key.split('.'):
            if not isinstance(node, Mapping) or part not in node:
                raise KeyError(f'no parameter {key!r} in {self.origin}')
            node = node[part]
        if not (isinstance(node, Mapping) and 'value' in node):
            raise KeyError(f'{key!r} is a section, not a parameter, in {self.origin}')
        return node

    def __getitem__(self, key: str) -> Any:
        return self._node(key)['value']

    def info(self, key: str) -> Parameter:
        n = self._node(key)
        return Parameter(n['value'], n.get('unit', ''), n.get('source', ''))

    def items(self):
        """All ``(dotted_key, Parameter)`` pairs, in file order."""
        def walk(node, prefix):
            for k, v in node.items():
                key = f'{prefix}{k}'
                if isinstance(v, Mapping) and 'value' in v:
                    yield key, Parameter(v['value'], v.get('unit', ''), v.get('source', ''))
                elif isinstance(v, Mapping):
                    yield from walk(v, key + '.')
        yield from walk(self._tree, '')

    def with_overrides(self, overrides: Mapping[str, Any], source: str = 'override') -> 'ParameterSet':
        """Copy with values replaced: ``{'car_body.mass': 35000.0}``."""
        tree = copy.deepcopy(self._tree)
        for key, value in overrides.items():
            node = tree
            parts = key.split('.')
            for part in parts[:-1]:
                if part not in node or not isinstance(node[part], dict):
                    raise ParameterError(f'cannot override {key!r}: no section {part!r}')
                node = node[part]
            if parts[-1] not in node:
                raise ParameterError(f'cannot override {key!r}: no such parameter')
            old = node[parts[-1]]
            node[parts[-1]] = {'value': value, 'unit': old.get('unit', ''), 'source': source}
        out = ParameterSet(tree, self.origin + ' + overrides')
        out.validate()
        return out

    def validate(self) -> None:
        """Every numeric value finite; masses, inertias, stiffnesses positive."""
        for key, p in self.items():
            values = p.value if isinstance(p.value, list) else [p.value]
            for v in values:
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise ParameterError(f'{self.origin}: {key} must be a number, got {v!r}')
                if not math.isfinite(v):
                    raise ParameterError(f'{self.origin}: {key} is not finite ({v!r})')
                leaf = key.rsplit('.', 1)[-1]
                must_be_positive = any(s in leaf for s in ('mass', 'I', 'stiffness', '_hz',
                                                          'length', 'radius', 'spacing'))
                if must_be_positive and not leaf.startswith('payload') and v <= 0:
                    raise ParameterError(f'{self.origin}: {key} must be positive, got {v!r} '
                                         f'{p.unit}')
                if v < 0 and leaf not in ('cog_height',):
                    raise ParameterError(f'{self.origin}: {key} must not be negative, got {v!r}')


def _merge(base: dict, extra: Mapping, path: str = '') -> dict:
    out = copy.deepcopy(base)
    for k, v in extra.items():
        here = f'{path}{k}'
        if isinstance(v, Mapping) and 'value' not in v:
            if k not in out:
                raise ParameterError(f'unknown parameter section {here!r}')
            out[k] = _merge(out[k], v, here + '.')
        else:
            if k not in out:
                raise ParameterError(f'unknown parameter {here!r}')
            if not isinstance(v, Mapping):
                v = {'value': v, 'unit': out[k].get('unit', ''), 'source': 'user file'}
            out[k] = dict(v)
    return out


def load_parameters(path: str | Path | None = None) -> ParameterSet:
    """Load the default parameters, merged with ``path`` when given."""
    text = resources.files('rail_core.data').joinpath(DEFAULT_FILE).read_text()
    tree = tomllib.loads(text)
    origin = f'rail_core/data/{DEFAULT_FILE}'
    if path is not None:
        path = Path(path)
        try:
            user = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ParameterError(f'{path}: no such parameter file') from None
        except tomllib.TOMLDecodeError as exc:
            raise ParameterError(f'{path}: not valid TOML ({exc})') from None
        tree = _merge(tree, user)
        origin = f'{origin} + {path}'
    params = ParameterSet(tree, origin)
    params.validate()
    return params
