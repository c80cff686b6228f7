"""rosbag2-compatible MCAP writing, without rclpy (so it is tested on its own).

What rosbag2's MCAP storage plugin (rosbag2_storage_mcap, Jazzy) writes, and so we do:

- profile ``ros2``; one Schema per type: encoding ``ros2msg``, name ``pkg/msg/Type``,
  data = the concatenated ``.msg`` text (:func:`rail_msgs_py.schemas.message_definition`);
- one Channel per topic: message encoding ``cdr``, metadata ``offered_qos_profiles``
  (the YAML of the publishers' QoS list, version-9 style: ``history: keep_last``,
  ``reliability: reliable``, durations as ``{sec, nsec}``) and ``topic_type_hash``
  (``RIHS01_...``);
- Messages: ``log_time`` = receive time (ns since the Unix epoch), ``publish_time`` =
  the message's ``header.stamp`` when its type starts with one (else the receive time);
  ``sequence`` = per-channel counter;
- at close, a Metadata record ``rosbag2`` with key ``serialized_metadata`` holding the
  bag-information YAML (version 9), then the summary section and footer.

Durability: messages go into chunks (``chunk_size``); :meth:`Ros2McapWriter.flush` closes
the open chunk and writes it to the file (the OS page cache survives a SIGKILL of the
process), so a killed run leaves every flushed chunk readable by a streaming reader; the
summary and footer, which ``rosbags`` and the seeking ``mcap`` reader need, are rewritten
from those chunks by :func:`rail_recorder.recover.recover`.
"""

from __future__ import annotations

import os
import struct
import time
from pathlib import Path
from typing import Dict, Iterable, Optional

import yaml
from mcap.writer import CompressionType, Writer

from rail_msgs_py import schemas as _schemas

__all__ = ['ROSBAG2_METADATA_VERSION', 'LOST_METADATA', 'qos_to_dict',
           'offered_qos_profiles_yaml',
           'header_stamp_ns', 'Ros2McapWriter', 'COMPRESSIONS', 'default_bag_path',
           'bag_metadata', 'serialized_bag_metadata']

#: rosbag2 bag-information version written by Jazzy.
ROSBAG2_METADATA_VERSION = 9
#: Metadata record of the recorder's losses: topic -> messages lost before they were
#: taken (decimal), or 'unknown' (read by ``rail_core.bag.info.bag_info``, which keeps
#: the same name: the core does not import this package).
LOST_METADATA = 'rail_recorder_lost'
COMPRESSIONS = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}
_NS = 1_000_000_000
_INFINITE_NS = 2 ** 63 - 1    # RMW_DURATION_INFINITE


def _duration(value) -> Dict[str, int]:
    """rmw_time_t as rosbag2 dumps it: ``{sec, nsec}``."""
    ns = getattr(value, 'nanoseconds', value)
    ns = int(ns) if ns is not None else 0
    if ns < 0 or ns > _INFINITE_NS:
        ns = _INFINITE_NS
    sec, nsec = divmod(ns, _NS)
    return {'sec': sec, 'nsec': nsec}


def _policy(value) -> str:
    name = getattr(value, 'name', str(value))
    return name.lower()


def qos_to_dict(qos) -> dict:
    """One ``rclpy.qos.QoSProfile`` as the mapping rosbag2 writes (version 9)."""
    return {
        'history': _policy(qos.history),
        'depth': int(qos.depth),
        'reliability': _policy(qos.reliability),
        'durability': _policy(qos.durability),
        'deadline': _duration(qos.deadline),
        'lifespan': _duration(qos.lifespan),
        'liveliness': _policy(qos.liveliness),
        'liveliness_lease_duration': _duration(qos.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }


def offered_qos_profiles_yaml(profiles: Iterable) -> str:
    """The ``offered_qos_profiles`` channel-metadata string (a YAML list; '' if empty)."""
    items = [p if isinstance(p, dict) else qos_to_dict(p) for p in profiles]
    if not items:
        return ''
    return yaml.safe_dump(items, sort_keys=False, default_flow_style=False)


_STAMP = struct.Struct('<iI')
_STAMP_BE = struct.Struct('>iI')


def header_stamp_ns(data: bytes) -> Optional[int]:
    """Leading ``builtin_interfaces/Time`` of a CDR message in ns (None if unreadable).

    Valid for types whose first field is a Header or a Time
    (:func:`rail_msgs_py.schemas.has_leading_stamp`): after the 4-byte encapsulation
    header (``00 01`` little endian, ``00 00`` big endian) come ``int32 sec`` and
    ``uint32 nanosec``.
    """
    if len(data) < 12 or data[0] != 0:
        return None
    if data[1] == 1:
        sec, nsec = _STAMP.unpack_from(data, 4)
    elif data[1] == 0:
        sec, nsec = _STAMP_BE.unpack_from(data, 4)
    else:
        return None
    if sec < 0 or nsec >= _NS:
        return None
    return sec * _NS + nsec


class _Topic:
    __slots__ = ('name', 'type', 'channel_id', 'qos', 'type_hash', 'count', 'stamped')

    def __init__(self, name, type_, channel_id, qos, type_hash, stamped):
        self.name, self.type, self.channel_id = name, type_, channel_id
        self.qos, self.type_hash, self.stamped = qos, type_hash, stamped
        self.count = 0


class Ros2McapWriter:
    """Write serialized (CDR) ROS 2 messages into an MCAP file the way rosbag2 does.

    Parameters
    ----------
    path : str or Path
        Output ``.mcap`` file (parent directories are created; an existing file is
        refused).
    chunk_size : int
        Chunk size in bytes (> 0); a chunk is also closed by every :meth:`flush`.
    compression : {'zstd', 'lz4', 'none'}
    ros_distro : str
        Written into the bag metadata.

    Examples
    --------
    >>> w = Ros2McapWriter('/tmp/x.mcap')                               # doctest: +SKIP
    >>> w.add_topic('/rail/measurements', 'sensor_msgs/msg/JointState')  # doctest: +SKIP
    >>> w.write('/rail/measurements', cdr_bytes, time.time_ns())         # doctest: +SKIP
    >>> w.close()                                                        # doctest: +SKIP
    """

    def __init__(self, path, chunk_size: int = 1024 * 1024, compression: str = 'zstd',
                 ros_distro: str = 'jazzy'):
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size <= 0:
            raise ValueError(f'chunk_size: must be a positive int (bytes), got {chunk_size!r}')
        if compression not in COMPRESSIONS:
            raise ValueError(f'compression: must be one of {sorted(COMPRESSIONS)}, '
                             f'got {compression!r}')
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f'path: {self.path} exists; refusing to overwrite a bag')
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, 'wb')
        self._writer = Writer(self._file, chunk_size=chunk_size,
                              compression=COMPRESSIONS[compression])
        self._writer.start(profile='ros2', library='rail_recorder (mcap python)')
        self._schema_ids: Dict[str, int] = {}
        self._topics: Dict[str, _Topic] = {}
        self.ros_distro = ros_distro
        self.compression = compression
        self.first_ns: Optional[int] = None
        self.last_ns: Optional[int] = None
        self.message_count = 0
        self.closed = False

    # ------------------------------------------------------------------ topics
    @property
    def topics(self) -> Dict[str, str]:
        """Topic name -> type of every registered topic."""
        return {name: t.type for name, t in self._topics.items()}

    def counts(self) -> Dict[str, int]:
        """Messages written per topic."""
        return {name: t.count for name, t in self._topics.items()}

    def add_topic(self, topic: str, msg_type: str, offered_qos: Iterable = (),
                  type_hash: Optional[str] = None) -> None:
        """Register a topic: Schema (once per type) and Channel records.

        Parameters
        ----------
        topic : str
            Fully qualified topic name.
        msg_type : str
            ``pkg/msg/Type``; its ``.msg`` files must be installed.
        offered_qos : iterable of QoSProfile or dict
            The publishers' profiles (written as ``offered_qos_profiles``).
        type_hash : str, optional
            ``RIHS01_...``; default: the installed type description's hash.
        """
        self._check_open()
        if not isinstance(topic, str) or not topic.startswith('/'):
            raise ValueError(f'topic: must be a fully qualified name, got {topic!r}')
        if topic in self._topics:
            raise ValueError(f'topic: {topic} is already registered')
        full = _schemas.normalise_type(msg_type)
        schema = _schemas.schema_for(full)
        if type_hash is None:
            type_hash = schema.type_hash
        if full not in self._schema_ids:
            self._schema_ids[full] = self._writer.register_schema(
                name=full, encoding=schema.encoding, data=schema.data)
        qos = [p if isinstance(p, dict) else qos_to_dict(p) for p in offered_qos]
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding='cdr', schema_id=self._schema_ids[full],
            metadata={'offered_qos_profiles': offered_qos_profiles_yaml(qos),
                      'topic_type_hash': type_hash})
        self._topics[topic] = _Topic(topic, full, channel_id, qos, type_hash,
                                     _schemas.has_leading_stamp(full))

    # ------------------------------------------------------------------ data
    def write(self, topic: str, data: bytes, log_time_ns: Optional[int] = None,
              publish_time_ns: Optional[int] = None) -> None:
        """Append one serialized message.

        ``log_time_ns`` defaults to now (``time.time_ns()``); ``publish_time_ns`` defaults
        to the message's leading stamp if its type has one, else ``log_time_ns``.
        """
        t = self._topics.get(topic)
        if t is None:
            raise KeyError(f'topic: {topic} is not registered')
        if self.closed:
            raise ValueError(f'bag {self.path} is closed')
        if log_time_ns is None:
            log_time_ns = time.time_ns()
        if publish_time_ns is None:
            publish_time_ns = header_stamp_ns(data) if t.stamped else None
            if publish_time_ns is None:
                publish_time_ns = log_time_ns
        t.count += 1
        self._writer.add_message(channel_id=t.channel_id, log_time=log_time_ns,
                                 data=bytes(data), publish_time=publish_time_ns,
                                 sequence=t.count)
        self.message_count += 1
        if self.first_ns is None or log_time_ns < self.first_ns:
            self.first_ns = log_time_ns
        if self.last_ns is None or log_time_ns > self.last_ns:
            self.last_ns = log_time_ns

    def flush(self) -> None:
        """Close the open chunk and push everything to the OS (survives SIGKILL)."""
        if not self.closed:
            self._writer.flush()

    def add_metadata(self, name: str, data: Dict[str, str]) -> None:
        """A Metadata record (string keys and values), e.g. :data:`LOST_METADATA`."""
        self._check_open()
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    # ------------------------------------------------------------------ metadata
    def bag_metadata(self) -> dict:
        """The rosbag2 bag-information mapping (version 9) of what was written so far."""
        return bag_metadata(self.path.name,
                            [{'name': t.name, 'type': t.type, 'qos': t.qos,
                              'type_hash': t.type_hash, 'count': t.count}
                             for t in self._topics.values()],
                            self.first_ns, self.last_ns, self.ros_distro)

    def close(self) -> Path:
        """Write the ``rosbag2`` metadata record, summary and footer; return the path."""
        if self.closed:
            return self.path
        self._writer.add_metadata('rosbag2', serialized_bag_metadata(self.bag_metadata()))
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        self.closed = True
        return self.path

    def _check_open(self) -> None:
        if self.closed:
            raise ValueError(f'bag {self.path} is closed')

    def __enter__(self) -> 'Ros2McapWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def bag_metadata(file_name: str, topics: Iterable[dict], first_ns: Optional[int],
                 last_ns: Optional[int], ros_distro: str = 'jazzy') -> dict:
    """rosbag2 bag-information mapping (version 9), as in ``metadata.yaml``.

    ``topics``: dicts with ``name, type, qos`` (list of QoS dicts), ``type_hash, count``.
    """
    topics = list(topics)
    count = sum(t['count'] for t in topics)
    start = first_ns or 0
    duration = (last_ns - first_ns) if (count and first_ns is not None) else 0
    return {
        'version': ROSBAG2_METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {'name': t['name'], 'type': t['type'],
                                'serialization_format': 'cdr',
                                'offered_qos_profiles': t['qos'],
                                'type_description_hash': t['type_hash']},
             'message_count': t['count']}
            for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [{'path': file_name,
                   'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration},
                   'message_count': count}],
        'custom_data': {},
        'ros_distro': ros_distro,
    }


def serialized_bag_metadata(metadata: dict) -> Dict[str, str]:
    """The data of the ``rosbag2`` MCAP metadata record."""
    return {'serialized_metadata': yaml.safe_dump(metadata, sort_keys=False,
                                                  default_flow_style=False)}


def default_bag_path(directory='bags', run: str = 'run') -> Path:
    """``<directory>/<run>_<YYYYmmdd_HHMMSS>.mcap`` (a suffix is added if taken)."""
    stamp = time.strftime('%Y%m%d_%H%M%S')
    base = Path(directory) / f'{run}_{stamp}'
    path, i = base.with_suffix('.mcap'), 1
    while path.exists():
        path, i = Path(f'{base}_{i}.mcap'), i + 1
    return path

