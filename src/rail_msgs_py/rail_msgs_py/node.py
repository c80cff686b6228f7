"""``RailNode``: the rclpy ``Node`` our nodes are: integers for double parameters, and a
warning for a parameter given but never declared.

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
float for an integer, a bool for a number are refused as before).

ROS 2 also ignores, without a word, a value given for a parameter the node does not
declare: ``speed_km: 160`` (for ``speed_kmh``) in a parameter file runs at the default
200 km/h. :meth:`RailNode.warn_undeclared_overrides`, called once a node has declared its
parameters, logs a WARN naming each such value and the closest declared name.
"""
from __future__ import annotations

import difflib
from typing import Any, List, Optional

from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.node import Node
from rclpy.parameter import Parameter

__all__ = ['RailNode']


def _as(kind: type, p: Parameter) -> Parameter:
    """The integer parameter ``p`` as a double (its number) or a string (its digits)."""
    if kind is float:
        return Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
    return Parameter(p.name, Parameter.Type.STRING, str(p.value))


class RailNode(Node):
    """``rclpy.node.Node`` taking integer values for double (and string) parameters and
    warning about values for undeclared ones (module docstring)."""

    def __init__(self, node_name: str, **kwargs):
        super().__init__(node_name, **kwargs)
        self.add_pre_set_parameters_callback(self._integers_as_declared)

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
