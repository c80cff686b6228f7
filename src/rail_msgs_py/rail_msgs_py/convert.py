"""numpy <-> message conversions for the 1 kHz loop, validated at the door.

Every conversion checks length and finiteness and raises :class:`MessageError` (a
``ValueError``) whose text says which message/argument is wrong and why; a node logs that
reason and drops the sample, it never propagates a NaN or a truncated vector.

Speed
-----
rclpy stores ``float64[]`` fields as ``array.array('d')``. Reading wraps that buffer with
``np.frombuffer`` (no per-element Python loop); writing assigns an ``array.array`` (the
setter's fast path) or, with the preallocated writers :class:`JointStateWriter` and
:class:`CommandWriter`, copies into the message's own buffer through a numpy view, so the
hot path allocates nothing but the stamp. ``fill_serialized`` goes one step further: it
patches the values and the stamp into a CDR template made once by rclpy's own
``serialize_message`` and returns bytes, which ``Publisher.publish`` hands to the
middleware as they are (no Python -> C message conversion). The templates are the exact
message with zeroed padding (:mod:`.cdr`): rclpy's buffer carries 4-8 bytes after the last
field, which the strict ``rosbags`` reader refuses in a bag, and leaves the alignment
padding uninitialised. Reading works the other way round: the nodes subscribe raw and
:class:`JointStateParser` reads the CDR bytes, through the remembered layout of the
stream when a message has it, else with the core's JointState reader
(:func:`rail_core.bag.cdr.read_joint_state`), in either case without the Python message
object that rclpy's ``deserialize_message`` builds. ``benchmarks/bench_cdr_read.py`` and
``benchmarks/bench_controller_step.py`` measure these paths against rclpy's.

Time stamps are integer nanoseconds of *simulation* time (``t_k = k * dt``), carried in
``header.stamp`` (``builtin_interfaces/Time``: ``sec`` int32, ``nanosec`` uint32).
"""

from __future__ import annotations

import array
import struct
from typing import NamedTuple, Optional, Sequence, Tuple

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from rail_core.bag.cdr import JOINT_STATE_ARRAYS, CdrError, CdrReader
from rail_core.bag.cdr import read_joint_state as read_joint_state_cdr

from .cdr import cdr_extent
from .channels import ACTUATOR_CHANNELS, MEASUREMENT_CHANNELS

__all__ = [
    'MessageError', 'ACTUATOR_DIM_LABEL', 'stamp_from_ns', 'ns_from_stamp',
    'stamp_from_seconds', 'as_vector', 'joint_state', 'read_joint_state',
    'measurements_to_msg', 'msg_to_measurements', 'forces_to_command', 'command_to_forces',
    'forces_to_stamped', 'stamped_to_forces', 'JointStateWriter', 'CommandWriter',
    'clock_serialized', 'JointStateView', 'JointStateParser', 'CdrFrame',
]

#: ``layout.dim[0].label`` of the command array (ros2_control forward-command convention).
ACTUATOR_DIM_LABEL = 'actuators'

_NS = 1_000_000_000
_MAX_NS = (2 ** 31) * _NS - 1          # Time.sec is int32
_FIELDS = JOINT_STATE_ARRAYS            # the float64 arrays of a JointState


class MessageError(ValueError):
    """A message (or the array meant for one) is malformed: wrong length, non-finite
    values, wrong channel names, wrong layout or a bad stamp."""


# ---------------------------------------------------------------------------- stamps
def _stamp_parts(t_ns: int) -> Tuple[int, int]:
    """``(sec, nanosec)`` of a non-negative time in integer nanoseconds, validated."""
    if type(t_ns) is not int:
        if isinstance(t_ns, (bool, float)) or not isinstance(t_ns, (int, np.integer)):
            raise MessageError(
                f'stamp: must be integer nanoseconds, got {type(t_ns).__name__}')
        t_ns = int(t_ns)
    if not 0 <= t_ns <= _MAX_NS:
        raise MessageError(f'stamp: {t_ns} ns is outside 0..{_MAX_NS} (int32 seconds)')
    return divmod(t_ns, _NS)


def stamp_from_ns(t_ns: int) -> Time:
    """``builtin_interfaces/Time`` of a non-negative time in integer nanoseconds."""
    sec, nanosec = _stamp_parts(t_ns)
    return Time(sec=sec, nanosec=nanosec)


def stamp_from_seconds(t_s: float) -> Time:
    """``builtin_interfaces/Time`` of a time in seconds, rounded to the nanosecond."""
    t_s = float(t_s)
    if not np.isfinite(t_s):
        raise MessageError(f'stamp: time {t_s} s is not finite')
    return stamp_from_ns(int(round(t_s * _NS)))


def ns_from_stamp(stamp) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time``."""
    if not 0 <= stamp.nanosec < _NS:
        raise MessageError(f'stamp: nanosec {stamp.nanosec} is outside 0..999999999')
    return stamp.sec * _NS + stamp.nanosec


# ---------------------------------------------------------------------------- vectors
def as_vector(values, n: int, what: str = 'values') -> np.ndarray:
    """``values`` as a finite float64 vector of length ``n``.

    Raises
    ------
    MessageError
        If it is not 1-D of length ``n`` or holds NaN/inf; the text names ``what``.
    """
    try:
        vec = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MessageError(f'{what}: not convertible to float64 ({exc})') from None
    if vec.shape != (n,):
        raise MessageError(f'{what}: expected {n} values, got shape {vec.shape}')
    if not np.isfinite(vec).all():
        bad = [int(i) for i in np.flatnonzero(~np.isfinite(vec))]
        raise MessageError(f'{what}: non-finite value at index {bad}')
    return vec


def _darray(vec: np.ndarray) -> array.array:
    buf = array.array('d')
    buf.frombytes(np.ascontiguousarray(vec, dtype=np.float64).tobytes())
    return buf


def _check_field(field: str) -> None:
    if field not in _FIELDS:
        raise ValueError(f'field: must be one of {_FIELDS}, got {field!r}')


def joint_state(values, names: Sequence[str], stamp_ns: int, field: str = 'position',
                frame_id: str = '') -> JointState:
    """A stamped signal vector as ``sensor_msgs/msg/JointState``.

    Parameters
    ----------
    values : array_like, shape (len(names),)
        Finite values, in the units of :data:`rail_msgs_py.channels.UNITS`.
    names : sequence of str
        Channel names, same order (``name[]``).
    stamp_ns : int
        Sample time (simulation time) in nanoseconds (``header.stamp``).
    field : {'position', 'velocity', 'effort'}
        Which array holds the values (forces: ``effort``); the others stay empty.
    frame_id : str
        ``header.frame_id`` (normally empty).
    """
    _check_field(field)
    vec = as_vector(values, len(names), f'{field} ({len(names)} channels)')
    msg = JointState()
    msg.header.stamp = stamp_from_ns(stamp_ns)
    msg.header.frame_id = frame_id
    msg.name = list(names)
    setattr(msg, field, _darray(vec))
    return msg


def read_joint_state(msg: JointState, names: Optional[Sequence[str]] = None,
                     field: str = 'position', copy: bool = True) -> Tuple[int, np.ndarray]:
    """Stamp (ns) and values of a ``JointState`` signal vector, validated.

    Parameters
    ----------
    msg : sensor_msgs.msg.JointState or JointStateView
    names : sequence of str, optional
        Expected channels. Same order: fast path; same set in another order: the values
        are reordered to ``names``; anything else raises.
    field : {'position', 'velocity', 'effort'}
    copy : bool
        False returns a read-only view of the message buffer (valid while ``msg`` lives).

    Raises
    ------
    MessageError
        Wrong or duplicated names, length mismatch, non-finite values, bad stamp.
    """
    _check_field(field)
    raw = getattr(msg, field)
    if type(msg) is JointStateView and (names is None or msg.name == names) \
            and len(raw) == len(msg.name) and np.isfinite(raw).all():
        return msg.stamp_ns, (raw.copy() if copy else raw)     # the usual case, quickly
    vals = (np.frombuffer(raw, dtype=np.float64) if isinstance(raw, array.array)
            else np.asarray(raw, dtype=np.float64))
    got = msg.name
    if names is not None:
        if len(got) != len(names) or tuple(got) != tuple(names):
            if sorted(got) != sorted(names) or len(set(got)) != len(got):
                raise MessageError(f'name: expected channels {list(names)}, got {list(got)}')
            index = [list(got).index(n) for n in names]
            vals = vals[index] if len(vals) == len(got) else vals
            copy = False  # fancy indexing already copied
    n = len(got) if names is None else len(names)
    if len(vals) != n:
        raise MessageError(f'{field}: {len(vals)} values for {n} channel names')
    if not np.isfinite(vals).all():
        bad = [int(i) for i in np.flatnonzero(~np.isfinite(vals))]
        raise MessageError(f'{field}: non-finite value at index {bad}')
    stamp_ns = msg.stamp_ns if isinstance(msg, JointStateView) else \
        ns_from_stamp(msg.header.stamp)
    return stamp_ns, (vals.copy() if copy else vals)


def measurements_to_msg(y, stamp_ns: int) -> JointState:
    """Measured y1..y8 (:data:`MEASUREMENT_CHANNELS` order) as a JointState."""
    return joint_state(y, MEASUREMENT_CHANNELS, stamp_ns, 'position')


def msg_to_measurements(msg: JointState) -> Tuple[int, np.ndarray]:
    """``(stamp_ns, y)`` with y in :data:`MEASUREMENT_CHANNELS` order."""
    return read_joint_state(msg, MEASUREMENT_CHANNELS, 'position')


def forces_to_stamped(u, stamp_ns: int) -> JointState:
    """Forces u1..u4 (N) as a stamped JointState (``effort[]``)."""
    return joint_state(u, ACTUATOR_CHANNELS, stamp_ns, 'effort')


def stamped_to_forces(msg: JointState) -> Tuple[int, np.ndarray]:
    """``(stamp_ns, u)`` of a stamped command or plant-force message."""
    return read_joint_state(msg, ACTUATOR_CHANNELS, 'effort')


# ---------------------------------------------------------------------------- commands
def _command_layout(msg: Float64MultiArray, n: int) -> None:
    dim = MultiArrayDimension(label=ACTUATOR_DIM_LABEL, size=n, stride=n)
    msg.layout.dim = [dim]
    msg.layout.data_offset = 0


def forces_to_command(u) -> Float64MultiArray:
    """Forces u1..u4 (N) as the ros2_control forward command (Float64MultiArray)."""
    vec = as_vector(u, len(ACTUATOR_CHANNELS), 'forces (4 actuators)')
    msg = Float64MultiArray()
    _command_layout(msg, len(ACTUATOR_CHANNELS))
    msg.data = _darray(vec)
    return msg


def command_to_forces(msg: Float64MultiArray) -> np.ndarray:
    """Forces u1..u4 (N) of a forward command, validated.

    An empty layout is accepted (ros2_control's forward_command_controller ignores it); a
    layout that is given must be one dimension labelled ``actuators`` of size 4, with
    ``data_offset`` 0.
    """
    n = len(ACTUATOR_CHANNELS)
    layout = msg.layout
    if layout.data_offset != 0:
        raise MessageError(f'layout.data_offset: must be 0, got {layout.data_offset}')
    if layout.dim:
        dim = layout.dim[0]
        if len(layout.dim) != 1 or dim.size != n or dim.label != ACTUATOR_DIM_LABEL:
            shape = [(d.label, d.size) for d in layout.dim]
            raise MessageError(f"layout.dim: expected [('{ACTUATOR_DIM_LABEL}', {n})], "
                               f'got {shape}')
    raw = msg.data
    vals = (np.frombuffer(raw, dtype=np.float64) if isinstance(raw, array.array)
            else np.asarray(raw, dtype=np.float64))
    if vals.shape != (n,):
        raise MessageError(f'data: expected {n} forces, got {len(vals)}')
    if not np.isfinite(vals).all():
        bad = [int(i) for i in np.flatnonzero(~np.isfinite(vals))]
        raise MessageError(f'data: non-finite force at index {bad}')
    return vals.copy()


# ---------------------------------------------------------------------------- writers
class JointStateWriter:
    """One preallocated JointState, refilled in place for every sample.

    ``fill`` validates first and writes only if the sample is good (a rejected sample
    leaves the previous content intact), then returns the same message object; publish
    it before the next ``fill`` (rclpy serialises during ``publish``).

    Parameters
    ----------
    names : sequence of str
        Channel names (fixed).
    field : {'position', 'velocity', 'effort'}
    frame_id : str
    """

    __slots__ = ('msg', 'names', 'field', '_view', '_n', '_what', '_cdr', '_cdr_view',
                 'last_serialized')

    def __init__(self, names: Sequence[str], field: str = 'position', frame_id: str = ''):
        _check_field(field)
        names = tuple(names)
        if not names or len(set(names)) != len(names):
            raise ValueError(f'names: must be non-empty and unique, got {names}')
        self.names = names
        self.field = field
        self._n = len(names)
        self._what = f'{field} ({self._n} channels)'
        self.msg = JointState()
        self.msg.header.frame_id = frame_id
        self.msg.name = list(names)
        buf = array.array('d', bytes(8 * self._n))
        setattr(self.msg, field, buf)
        self._view = np.frombuffer(getattr(self.msg, field), dtype=np.float64)
        self._cdr, self._cdr_view = _cdr_template(self.msg, self._view, stamped=True)
        self.last_serialized: bytes = b''

    def _check(self, values) -> np.ndarray:
        vec = values if (type(values) is np.ndarray and values.dtype == np.float64
                         and values.shape == (self._n,)) else as_vector(values, self._n,
                                                                        self._what)
        if not np.isfinite(vec).all():
            as_vector(vec, self._n, self._what)   # raises with the index
        return vec

    def fill(self, values, stamp_ns: int) -> JointState:
        """Validate ``values`` and ``stamp_ns``, copy them into :attr:`msg`, return it."""
        vec = self._check(values)
        stamp = stamp_from_ns(stamp_ns)
        self._view[:] = vec
        self.msg.header.stamp = stamp
        return self.msg

    def fill_serialized(self, values, stamp_ns: int) -> bytes:
        """The same message as :meth:`fill` would give, already serialized (CDR bytes
        for ``Publisher.publish``; rclpy then skips its per-message conversion), cut at
        the end of the last field and with zeroed padding (:mod:`.cdr`). Only the stamp and
        the values change; :attr:`msg` is not touched. Also kept as
        :attr:`last_serialized` (to re-send)."""
        vec = self._check(values)
        sec, nanosec = _stamp_parts(stamp_ns)
        self._cdr_view[:] = vec
        _STAMP.pack_into(self._cdr, 4, sec, nanosec)
        self.last_serialized = bytes(self._cdr)
        return self.last_serialized


class CommandWriter:
    """One preallocated forward-command Float64MultiArray, refilled in place."""

    __slots__ = ('msg', '_view', '_n', '_cdr', '_cdr_view')

    def __init__(self, n: int = len(ACTUATOR_CHANNELS)):
        self._n = n
        self.msg = Float64MultiArray()
        _command_layout(self.msg, n)
        self.msg.data = array.array('d', bytes(8 * n))
        self._view = np.frombuffer(self.msg.data, dtype=np.float64)
        self._cdr, self._cdr_view = _cdr_template(self.msg, self._view, stamped=False)

    def _check(self, u) -> np.ndarray:
        vec = u if (type(u) is np.ndarray and u.dtype == np.float64
                    and u.shape == (self._n,)) else as_vector(u, self._n, 'forces')
        if not np.isfinite(vec).all():
            as_vector(vec, self._n, f'forces ({self._n} actuators)')
        return vec

    def fill(self, u) -> Float64MultiArray:
        """Validate the forces ``u`` (N), copy them into :attr:`msg`, return it."""
        self._view[:] = self._check(u)
        return self.msg

    def fill_serialized(self, u) -> bytes:
        """:meth:`fill`'s message as CDR bytes (see :meth:`JointStateWriter.fill_serialized`)."""
        self._cdr_view[:] = self._check(u)
        return bytes(self._cdr)


_STAMP = struct.Struct('<iI')          # builtin_interfaces/Time in little-endian CDR
_CDR_LE = b'\x00\x01\x00\x00'         # encapsulation header: plain CDR, little endian


def _cdr_template(msg, view: np.ndarray, stamped: bool):
    """A serialized copy of ``msg`` and a float64 view onto the bytes of the array that
    ``view`` shows, found by serializing a sentinel pattern (so the layout is rclpy's own,
    not re-derived here); for a ``stamped`` message the stamp must be the first field.
    The copy is the exact message with zeros as alignment padding (:mod:`.cdr`): rclpy's
    buffer ends with 4-8 bytes after the last field, which strict CDR readers (rosbags)
    refuse in a bag, and its padding is whatever was in memory, which would make equal
    samples give different bytes."""
    saved = view.copy()
    sentinel = (np.arange(1, view.size + 1) * np.pi * 1e-300).astype(np.float64)
    view[:] = sentinel
    stamp_before = None
    if stamped:
        stamp_before = msg.header.stamp
        msg.header.stamp = Time(sec=0x12345678, nanosec=0x1ABCDEF0)
    try:
        raw = bytearray(serialize_message(msg))
    finally:
        view[:] = saved
        if stamped:
            msg.header.stamp = stamp_before
    if raw[:4] != _CDR_LE:
        raise RuntimeError(f'{type(msg).__name__}: serialized with encapsulation '
                           f'{bytes(raw[:4])!r}, expected little-endian CDR')
    if stamped and _STAMP.unpack_from(raw, 4) != (0x12345678, 0x1ABCDEF0):
        raise RuntimeError(f'{type(msg).__name__}: the stamp is not the first field')
    extent = cdr_extent(raw, type(msg))
    del raw[extent.end:]
    for a, b in extent.padding:
        raw[a:b] = bytes(b - a)
    if not view.size:
        return raw, np.zeros(0)
    pattern = sentinel.tobytes()
    at = raw.find(pattern)
    if at < 0 or raw.find(pattern, at + 1) >= 0:
        raise RuntimeError(f'{type(msg).__name__}: values not found once in the CDR bytes')
    return raw, np.frombuffer(raw, dtype=np.float64, count=view.size, offset=at)


def clock_serialized(t_ns: int) -> bytes:
    """``rosgraph_msgs/Clock`` of ``t_ns`` as CDR bytes (a Time: sec, nanosec)."""
    return _CDR_LE + _STAMP.pack(*_stamp_parts(t_ns))


# ---------------------------------------------------------------------------- raw reading
_F8 = np.dtype('<f8')     # passed positionally: np.frombuffer's keywords cost more


class JointStateView:
    """A ``sensor_msgs/msg/JointState`` read straight from its CDR bytes
    (:class:`JointStateParser`): the fields the loop needs, no rclpy message object.

    ``stamp_ns`` is the header stamp in integer nanoseconds; ``position``, ``velocity``
    and ``effort`` are read-only float64 views of the bytes; ``name`` is a tuple of str.
    :func:`read_joint_state` takes it like a message.
    """

    __slots__ = ('stamp_ns', 'frame_id', 'name', 'position', 'velocity', 'effort')

    def __repr__(self) -> str:
        return (f'JointStateView(stamp_ns={self.stamp_ns}, name={self.name}, '
                f'position={self.position}, velocity={self.velocity}, effort={self.effort})')


class CdrFrame(NamedTuple):
    """The byte layout of a JointState stream whose messages differ only in the stamp and
    the values (:attr:`JointStateParser.frame`): a message of the stream is ``template``
    in every byte but 4-12 (the stamp) and the ``n`` float64 of ``field`` at byte ``at``.
    The controller reads such messages in the same compiled call as its update
    (:mod:`rail_core.compiled`, ``frame_lti_limits``)."""

    template: np.ndarray      # uint8, a whole message of the stream
    at: int
    n: int
    field: str


class JointStateParser:
    """Parse serialized JointState messages (a raw subscription's bytes), fast.

    rclpy's deserialization builds a Python message with its strings and arrays; this
    reads the little-endian CDR directly: the stamp, the frame id, the names and the
    three float64 sequences as views. A truncated or malformed message raises
    :class:`MessageError` saying where.

    A stream repeats its layout: the same frame id, names and array lengths, only the
    stamp and the values change. So the layout of the last message with exactly one
    non-empty array (every rail signal topic) is remembered as its size and the bytes
    before and after the stamp and the values; a message that matches it in two bytes
    comparisons is read as the stamp and one ``np.frombuffer`` (the frame id and the name
    tuple are the remembered objects). Anything else is read by the core's JointState
    reader (:func:`rail_core.bag.cdr.read_joint_state`, the one the bag reader uses),
    given the last name block so that repeated names are compared, not decoded.
    """

    def __init__(self):
        self._end = 0              # general path: where the last message's fields ended
        self._block = None         # NameBlock (count + strings) of the last message
        # fast path: (size, value offset, value count, field, head, tail, frame id, names)
        self._layout: Optional[tuple] = None
        #: the :class:`CdrFrame` of the message just read, when it has exactly one
        #: non-empty array, else None
        self.frame: Optional[CdrFrame] = None

    def __call__(self, data) -> JointStateView:
        lay = self._layout
        if lay is not None:
            size, at, n, field, head, tail, frame_id, names = lay
            if len(data) == size and data[12:at] == head and data[at + 8 * n:] == tail \
                    and data[:4] == _CDR_LE:
                sec, nanosec = _STAMP.unpack_from(data, 4)
                if nanosec < _NS:
                    v = JointStateView()
                    v.stamp_ns = sec * _NS + nanosec
                    v.frame_id = frame_id
                    v.name = names
                    v.position = v.velocity = v.effort = _EMPTY
                    setattr(v, field, np.frombuffer(data, _F8, n, at))
                    return v
        try:
            return self._parse(data)
        except MessageError:
            raise
        except (struct.error, ValueError) as exc:       # incl. UnicodeDecodeError
            raise MessageError(f'JointState: malformed CDR ({len(data)} bytes): '
                               f'{exc}') from None

    def _parse(self, data) -> JointStateView:
        self._layout = self.frame = None
        if data[:4] != _CDR_LE:
            raise MessageError(f'JointState: encapsulation {bytes(data[:4])!r} is not '
                               'little-endian CDR')
        try:
            js = read_joint_state_cdr(CdrReader(data, 'JointState'), self._block)
        except CdrError as exc:
            raise MessageError(str(exc)) from None
        if js.nanosec >= _NS:
            raise MessageError(f'stamp: nanosec {js.nanosec} is outside 0..999999999')
        v = JointStateView()
        v.stamp_ns = js.sec * _NS + js.nanosec
        v.frame_id = js.frame_id
        v.name = js.names.names
        self._block = js.names
        filled = []
        for field, (at, n) in zip(_FIELDS, js.arrays):
            if n:
                setattr(v, field, np.frombuffer(data, _F8, n, at))
                filled.append((at, n, field))
            else:
                setattr(v, field, _EMPTY)
        self._end = js.end
        if len(filled) == 1:
            at, n, field = filled[0]
            end = len(data)
            self._layout = (end, at, n, field, bytes(data[12:at]), bytes(data[at + 8 * n:]),
                            v.frame_id, v.name)
            self.frame = CdrFrame(np.frombuffer(data, np.uint8, end).copy(), at, n, field)
        return v


_EMPTY = np.zeros(0)
_EMPTY.flags.writeable = False
