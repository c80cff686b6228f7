"""Parameter schemas of the nodes, and the checks of a value against them (no ROS).

A node's parameters are a :class:`Schema`: one :class:`Param` per parameter with its name,
default (which gives its type), description, range or choices, and whether it is read-only
once the node runs, held apart from the node's logic in the manner of ros2_controllers'
generated parameter libraries (generate_parameter_library). The schema is the one place a
parameter is defined: :meth:`rail_msgs_py.node.RailNode.declare_schema` declares it on the
node (a ``ParameterDescriptor`` per parameter: description, read-only, range, choices) and
checks every value given at the door, at start and in a set at run time, with the reason
of a refusal; :meth:`Schema.validate` and :meth:`Schema.validate_all` are the same checks
for code without a node (an offline run built from the same parameters).

Types follow the default: ``bool``, ``int``, ``float``, ``str``, or a tuple of strings (a
string array; the empty tuple declares an empty one).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Dict, Iterator, Optional, Tuple

__all__ = ['Param', 'Schema', 'kind_of', 'choices_text']

#: the kinds of parameter a schema holds, by the type of the default
KINDS = ('bool', 'integer', 'double', 'string', 'string_array')


def kind_of(default: Any) -> str:
    """The kind (:data:`KINDS`) of a parameter with this default."""
    if isinstance(default, bool):
        return 'bool'
    if isinstance(default, int):
        return 'integer'
    if isinstance(default, float):
        return 'double'
    if isinstance(default, str):
        return 'string'
    if isinstance(default, tuple) and all(isinstance(v, str) for v in default):
        return 'string_array'
    raise TypeError(f'no parameter kind for a default of type {type(default).__name__}')


def choices_text(choices: Tuple[str, ...]) -> str:
    """``'a' or 'b'``, ``'a', 'b' or 'c'``: the choices as a reason names them."""
    quoted = [repr(c) for c in choices]
    return quoted[0] if len(quoted) == 1 else f"{', '.join(quoted[:-1])} or {quoted[-1]}"


@dataclasses.dataclass(frozen=True)
class Param:
    """One parameter of a node.

    ``range`` (numbers, inclusive) and ``choices`` (strings) are checked here and written
    into the descriptor; ``check`` (a value of the right type -> the reason it is refused,
    or None) holds what they cannot say (a file that must exist, an open bound), and runs
    before the range, so its reason is the one given for a value it covers.
    """
    name: str
    default: Any
    description: str
    range: Optional[Tuple[float, float]] = None
    choices: Optional[Tuple[str, ...]] = None
    read_only: bool = True
    check: Optional[Callable[[Any], Optional[str]]] = dataclasses.field(default=None,
                                                                         compare=False)

    def __post_init__(self):
        kind = kind_of(self.default)            # TypeError for a default of no kind
        if self.range is not None and kind not in ('integer', 'double'):
            raise TypeError(f'{self.name}: a range for a {kind} parameter')
        if self.choices is not None and kind != 'string':
            raise TypeError(f'{self.name}: choices for a {kind} parameter')
        if not self.description:
            raise ValueError(f'{self.name}: no description')

    @property
    def kind(self) -> str:
        return kind_of(self.default)

    def validate(self, value: Any) -> Optional[str]:
        """The reason ``value`` is not acceptable for this parameter (None if it is)."""
        reason = self._type_reason(value)
        if reason is None and self.check is not None:
            reason = self.check(value)
        if reason is not None:
            return reason
        if self.range is not None:
            lo, hi = self.range
            if not lo <= value <= hi:
                return f'{self.name} = {value!r} is outside {lo:g} .. {hi:g}'
        if self.choices is not None and value not in self.choices:
            return f'{self.name} must be one of {choices_text(self.choices)}, got {value!r}'
        return None

    def _type_reason(self, value: Any) -> Optional[str]:
        kind, name = self.kind, self.name
        if kind == 'bool':
            return None if isinstance(value, bool) else f'{name} must be a bool, got {value!r}'
        if kind in ('integer', 'double'):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return f'{name} must be a number, got {value!r}'
            if kind == 'integer' and not float(value).is_integer():
                return f'{name} must be an integer, got {value!r}'
            if not math.isfinite(value):
                return f'{name} must be finite, got {value!r}'
            return None
        if kind == 'string':
            return None if isinstance(value, str) else \
                f'{name} must be a string, got {value!r}'
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            return f'{name} must be a list of strings, got {value!r}'
        return None


class Schema:
    """The parameters of a node, in declaration order (iterable of :class:`Param`)."""

    def __init__(self, *params: Param):
        self.params = tuple(params)
        self._by_name: Dict[str, Param] = {p.name: p for p in self.params}
        if len(self._by_name) != len(self.params):
            raise ValueError('a schema names a parameter twice')

    def __iter__(self) -> Iterator[Param]:
        return iter(self.params)

    def __len__(self) -> int:
        return len(self.params)

    def __contains__(self, name: str) -> bool:
        return name in self._by_name

    def __getitem__(self, name: str) -> Param:
        return self._by_name[name]

    @property
    def names(self) -> Tuple[str, ...]:
        return tuple(p.name for p in self.params)

    def defaults(self) -> Dict[str, Any]:
        """Every parameter's default (string arrays as lists, as ROS gives them)."""
        return {p.name: list(p.default) if p.kind == 'string_array' else p.default
                for p in self.params}

    def validate(self, name: str, value: Any) -> Optional[str]:
        """The reason ``value`` is not acceptable for parameter ``name`` (None if it is)."""
        p = self._by_name.get(name)
        if p is None:
            return f'unknown parameter {name!r}'
        return p.validate(value)

    def validate_all(self, params: Dict[str, Any]) -> Dict[str, Any]:
        """The defaults updated with ``params``, every value checked (ValueError with the
        reason of the first refused one)."""
        full = self.defaults()
        unknown = sorted(set(params) - set(full))
        if unknown:
            raise ValueError(f'unknown parameter(s) {unknown}')
        full.update(params)
        for k, v in full.items():
            reason = self.validate(k, v)
            if reason:
                raise ValueError(reason)
        return full
