"""``RailNode``: the rclpy ``Node`` our nodes are: a parameter schema declared in one call,
integers for double parameters, and a warning for a parameter given but never declared.

:meth:`RailNode.declare_schema` declares a node's :class:`~rail_msgs_py.params.Schema`:
every parameter with a ``ParameterDescriptor`` (description, read-only, range, choices), a
value given on the command line or in a parameter file checked against the schema before
it is taken (``ValueError`` with the reason: the node does not start), and every set at run
time checked the same way (``SetParametersResult(successful=False, reason=...)``; rclpy
itself refuses a set of a read-only parameter, with its reason). The node's own reaction
to an accepted set is the ``on_change`` it passes.

ROS 2 types parameters strictly: a parameter declared with a float default refuses an
integer, so ``-p speed_kmh:=160``, ``speed_kmh: 160`` in a YAML parameter file or a set
of ``force_limit_n`` to ``30000`` stops the node at start (``InvalidParameterTypeException:
Trying to set parameter 'speed_kmh' to '160' of type 'INTEGER', expecting type 'DOUBLE'``)
or fails the set. It is a known trap (ros2/rclcpp#979, ros-controls/ros2_controllers#136);
an engineer writing a speed or a force does not think of its decimal point. A
``RailNode`` takes an integer for a double parameter as that number: the override, from
the command line or a parameter file, is converted when the parameter is declared, and a
set (``ros2 param set``, ``set_parameters``) by a pre-set callback, before the node's own
validation sees it. In the same way an integer for a string parameter is taken as its
digits: ``-p cpu_affinity:=1`` (the CLI and YAML read ``1`` as an integer, ``2-3`` as a
string); for any other string parameter the node's own validation then names what is wrong
with the text. Everything else stays as strict as ROS makes it (a string for a double, a
float for an integer, a bool for a number are refused).

ROS 2 also ignores, without a word, a value given for a parameter the node does not
declare: ``speed_km: 160`` (for ``speed_kmh``) in a parameter file runs at the default
200 km/h. :meth:`RailNode.warn_undeclared_overrides`, called once a node has declared its
parameters (:meth:`RailNode.declare_schema` calls it), logs a WARN naming each such value
and the closest declared name. A mapping given for a declared parameter (``speed_kmh:
{value: 160}``, which ROS reads as ``speed_kmh.value``) is refused with a ValueError.
"""
from __future__ import annotations

import difflib
from typing import Any, Callable, Dict, List, Optional

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_service import ParameterService

from .params import Param, Schema

__all__ = ['RailNode', 'descriptor']


def _as(kind: type, p: Parameter) -> Parameter:
    """The integer parameter ``p`` as a double (its number) or a string (its digits)."""
    if kind is float:
        return Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
    return Parameter(p.name, Parameter.Type.STRING, str(p.value))


def descriptor(p: Param) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` of ``p``: description, read-only, range, choices."""
    d = ParameterDescriptor(description=p.description, read_only=p.read_only)
    if p.choices:
        d.additional_constraints = f'one of {list(p.choices)}'
    if p.range is not None:
        lo, hi = p.range
        if p.kind == 'integer':
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                         to_value=float(hi), step=0.0)]
    return d


class RailNode(Node):
    """``rclpy.node.Node`` declaring a parameter schema, taking integer values for double
    (and string) parameters and warning about values for undeclared ones (module
    docstring)."""

    def __init__(self, node_name: str, **kwargs):
        # the parameter services start once the schema is declared: a client that finds
        # them (they are in the graph at once) could otherwise list the node while it has
        # declared none or part of its parameters
        self._start_parameter_services = kwargs.pop('start_parameter_services', True)
        super().__init__(node_name, start_parameter_services=False, **kwargs)
        self.add_pre_set_parameters_callback(self._integers_as_declared)
        self._schema: Optional[Schema] = None
        self._on_change: Optional[Callable[[Dict[str, Any]], None]] = None

    def publishers_of(self, topic: str, others_only: bool = False) -> List[str]:
        """The fully qualified names of the nodes publishing on ``topic`` in the ROS graph
        (sorted; a node with two publishers is named twice), without this node's own
        with ``others_only``."""
        me = self.get_fully_qualified_name()
        names = sorted(f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                       for i in self.get_publishers_info_by_topic(topic))
        return [n for n in names if not (others_only and n == me)]

    def subscribers_of(self, topic: str) -> List[str]:
        """The fully qualified names of the nodes subscribed to ``topic`` in the ROS graph
        (sorted; a node with two subscriptions is named twice)."""
        return sorted(f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                      for i in self.get_subscriptions_info_by_topic(topic))

    def declare_parameter(self, name: str, value: Any = None,
                          descriptor: Optional[ParameterDescriptor] = None,
                          ignore_override: bool = False) -> Parameter:
        if type(value) in (float, str) and not ignore_override:
            # rclpy keeps the command line's and the parameter files' values here, by name
            # (no public accessor); replaced before the declaration reads it
            override = self._parameter_overrides.get(name)
            if override is not None and override.type_ == Parameter.Type.INTEGER:
                self._parameter_overrides[name] = _as(type(value), override)
        return super().declare_parameter(name, value, descriptor, ignore_override)

    def declare_schema(self, schema: Schema,
                       on_change: Optional[Callable[[Dict[str, Any]], None]] = None
                       ) -> Dict[str, Any]:
        """Declare every parameter of ``schema`` and return their values (module docstring).

        A value given for a parameter (command line, parameter file) that the schema
        refuses raises ValueError with the reason. ``on_change(changes)`` gets the new
        values of each accepted set at run time (a dict by name); a ValueError from it
        refuses the set with its text.
        """
        if self._schema is not None:
            raise RuntimeError(f'{self.get_name()}: a parameter schema is declared already')
        self._schema = schema
        self.add_on_set_parameters_callback(self._check_set)
        for name in sorted(self._parameter_overrides):
            head = name.split('.', 1)[0]
            if name not in schema and head in schema:
                raise ValueError(f'{head} is given as a mapping ({name}); expected a '
                                 f'{schema[head].kind}')
        for p in schema:
            self._check_override(p)
            if p.kind == 'string_array':
                # an empty list would be inferred as a byte array: declared by type then
                value = list(p.default) if p.default else Parameter.Type.STRING_ARRAY
            else:
                value = p.default
            declared = self.declare_parameter(p.name, value, descriptor(p))
            if declared.type_ == Parameter.Type.NOT_SET:
                # declared by type and given no value: rclpy leaves it unset, and the
                # node's parameter services then answer a get or describe of all its
                # parameters with nothing; it holds the empty list (rclpy keeps the values
                # here, by name: no public call sets a read-only parameter's first value)
                self._parameters[p.name] = Parameter(p.name, Parameter.Type.STRING_ARRAY, [])
        self.warn_undeclared_overrides()
        self._on_change = on_change
        if self._start_parameter_services:
            self._parameter_service = ParameterService(self)
        return {p.name: self._value_of(p) for p in schema}

    def _check_override(self, p: Param) -> None:
        override = self._parameter_overrides.get(p.name)
        if override is None:
            return
        value = override.value
        if override.type_ == Parameter.Type.INTEGER and p.kind in ('double', 'string'):
            value = _as(float if p.kind == 'double' else str, override).value
        reason = p.validate(value)
        if reason is not None:
            raise ValueError(reason)

    def _value_of(self, p: Param) -> Any:
        try:
            return self.get_parameter(p.name).value
        except ParameterUninitializedException:          # an empty string array
            return list(p.default)

    def _check_set(self, parameters: List[Parameter]) -> SetParametersResult:
        changes = {}
        for prm in parameters:
            if prm.name not in self._schema or prm.type_ == Parameter.Type.NOT_SET:
                continue            # rclpy's own (use_sim_time); an empty array declared
            reason = self._schema.validate(prm.name, prm.value)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
            changes[prm.name] = prm.value
        if changes and self._on_change is not None:
            try:
                self._on_change(changes)
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _integers_as_declared(self, parameters: List[Parameter]) -> List[Parameter]:
        out = []
        for p in parameters:
            if p.type_ == Parameter.Type.INTEGER and self.has_parameter(p.name):
                declared = self.describe_parameter(p.name).type
                if declared == ParameterType.PARAMETER_DOUBLE:
                    p = _as(float, p)
                elif declared == ParameterType.PARAMETER_STRING:
                    p = _as(str, p)
            out.append(p)
        return out

    def warn_undeclared_overrides(self) -> List[str]:
        """WARN for each value given (command line, parameter file) for a parameter this
        node has not declared (ROS 2 would ignore it silently); returns their names."""
        unknown = sorted(n for n in self._parameter_overrides if not self.has_parameter(n))
        declared = sorted(self.list_parameters([], 0).names)
        for name in unknown:
            close = difflib.get_close_matches(name, declared, n=1)
            self.get_logger().warning(
                f"parameter '{name}' is given but {self.get_name()} has no such parameter: "
                'ignored' + (f" (did you mean '{close[0]}'?)" if close else ''))
        return unknown
