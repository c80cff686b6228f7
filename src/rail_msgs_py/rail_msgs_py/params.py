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

Parameter files (ROS 2 YAML, one section per node) are checked before rclpy reads them
(:func:`check_params_files`, :func:`params_file_args`): malformed YAML, a file that is not
``node: {ros__parameters: {...}}``, and a section whose name is a misspelling of one of
our nodes' (:data:`NODE_NAMES`; ROS 2 would ignore it without a word) are a
:class:`ParamsFileError` with one line naming the file and the fault; with ``schemas``
(node name -> :class:`Schema`, the launcher's check) every value is checked against its
node's schema too, and a section for no node of ``schemas`` is refused.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Tuple

import yaml

__all__ = ['Param', 'Schema', 'kind_of', 'choices_text', 'NODE_NAMES', 'ParamsFileError',
           'params_file_args', 'check_params_files', 'read_params_file']

#: the names of our nodes, the sections of their parameter files
NODE_NAMES = ('rail_sim', 'rail_controller', 'rail_recorder')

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


class ParamsFileError(ValueError):
    """A parameter file that cannot be read, is not ROS 2 parameter YAML, names a section
    wrongly or holds a value its node's schema refuses (one line: file and fault)."""


def params_file_args(argv: Sequence[str]) -> List[str]:
    """The files of the ``--params-file FILE`` arguments in ``argv`` (ROS arguments)."""
    argv = list(argv)
    return [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == '--params-file']


def read_params_file(path: str) -> Dict[str, Dict[str, Any]]:
    """The sections of a ROS 2 parameter file: ``{node name: {parameter: value}}``
    (a namespaced section ``/ns/node`` or ``ns: {node: ...}`` by its node name, nested
    parameter mappings as dotted names, as rcl reads them). ParamsFileError with the
    reason."""
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ParamsFileError(f'{path}: cannot read the parameter file ({exc})') from None
    try:
        tree = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        problem = getattr(exc, 'problem', None) or str(exc).splitlines()[0]
        raise ParamsFileError(f'{path}: not valid YAML ({problem}{where})') from None
    if tree is None:
        return {}
    if not isinstance(tree, dict):
        raise ParamsFileError(f'{path}: not a ROS 2 parameter file (expected node sections '
                              f'"<node>: {{ros__parameters: {{...}}}}", got a '
                              f'{type(tree).__name__})')
    sections: Dict[str, Dict[str, Any]] = {}
    _sections(path, tree, '', sections)
    return sections


def _sections(path: str, tree: dict, prefix: str, out: dict) -> None:
    for key, value in tree.items():
        name = f'{prefix}/{key}'.lstrip('/') if prefix else str(key).lstrip('/')
        if not isinstance(value, dict):
            raise ParamsFileError(f'{path}: section {name!r} is not a mapping (expected '
                                  f'"{name}: {{ros__parameters: {{...}}}}")')
        if 'ros__parameters' in value:
            params = value['ros__parameters']
            if params is None:
                params = {}
            if not isinstance(params, dict):
                raise ParamsFileError(f'{path}: {name}: ros__parameters is not a mapping')
            flat: Dict[str, Any] = {}
            _flatten(params, '', flat)
            out.setdefault(name.rsplit('/', 1)[-1], {}).update(flat)
        else:
            _sections(path, value, name, out)       # a namespace level


def _flatten(params: dict, prefix: str, out: dict) -> None:
    for k, v in params.items():
        name = f'{prefix}{k}'
        if isinstance(v, dict):
            _flatten(v, name + '.', out)
        else:
            out[name] = v


def check_params_files(files: Sequence[str], schemas: Optional[Dict[str, 'Schema']] = None,
                       node_names: Sequence[str] = NODE_NAMES) -> Dict[str, Dict[str, Any]]:
    """Check the parameter files (module docstring); returns the merged sections (later
    files over earlier ones). ParamsFileError with one line for the first fault."""
    merged: Dict[str, Dict[str, Any]] = {}
    known = tuple(schemas) if schemas is not None else tuple(node_names)
    for f in files:
        for name, params in read_params_file(f).items():
            if '*' in name or name in known:
                pass
            elif schemas is not None or difflib.get_close_matches(name, known, n=1):
                close = difflib.get_close_matches(name, known, n=1)
                raise ParamsFileError(
                    f"{f}: section {name!r} names no node here ({', '.join(known)})"
                    + (f"; did you mean {close[0]!r}?" if close else '')
                    + ' (its parameters would be ignored)')
            if schemas is not None:
                for target in (known if '*' in name else (name,)):
                    _check_values(f, target, params, schemas[target], wildcard='*' in name)
            merged.setdefault(name, {}).update(params)
    return merged


def _check_values(path: str, node: str, params: dict, schema: 'Schema',
                  wildcard: bool) -> None:
    for pname, value in params.items():
        head = pname.split('.', 1)[0]
        if pname not in schema:
            if '.' in pname and head in schema:
                raise ParamsFileError(f'{path}: {node}: {head} is given as a mapping '
                                      f'({pname}); expected a {schema[head].kind}')
            continue                 # not this node's (the node warns about its own)
        p = schema[pname]
        if isinstance(value, int) and not isinstance(value, bool):
            value = float(value) if p.kind == 'double' else \
                str(value) if p.kind == 'string' else value
        reason = p.validate(value)
        if reason is not None and not wildcard:
            raise ParamsFileError(f'{path}: {node}: {reason}')
