"""Fast DDS set-up of a participant that talks UDPv4 only (no shared memory).

Two kinds of launcher process need it:

- the nodes of a two-host run (:mod:`rail_bringup.netns`): ``/dev/shm`` is the same in
  both network namespaces and would carry the traffic past the link;
- the live view (:mod:`rail_bringup.live`) on one host: Fast DDS's shared-memory
  transport takes a reader's process that stops serving its port (stopped by SIGSTOP,
  descheduled for long, or dead) for a dead one, and the writer then waits 1 s in the
  publish call for the port's health check, more than once, enough to trip the
  controller's watchdog. Over UDP a datagram for a reader that does not read is dropped
  at its socket and the writer never waits.

The profile (:func:`udp_only_xml`) has UDPv4 as the only transport, on the interface of
address ``own`` only, unicast discovery to static initial peers, no multicast locator, and
socket buffers of :data:`SOCKET_BUFFER_BYTES`. ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``
makes rmw_fastrtps take the profile as it is: with ``LOCALHOST`` it sets up its own
transports (shared memory among them) and ignores the profile's.
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, Sequence

__all__ = ['SOCKET_BUFFER_BYTES', 'ENV_OVERRIDES', 'LOOPBACK_PARTICIPANTS', 'udp_only_xml',
           'udp_only_env', 'local_udp_env']

#: UDP socket buffers asked for (the kernel caps them at net.core.rmem_max/wmem_max): with
#: shared memory gone, a reader's socket buffer is all that holds the 1 kHz streams while
#: it is descheduled; the default (~208 KiB, a fifth of a second of the recorder's four
#: streams) lost samples at the recorder on a loaded host.
SOCKET_BUFFER_BYTES = 4 * 1024 * 1024
#: Environment that would change the DDS set-up of the profile (removed for the process).
ENV_OVERRIDES = ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS', 'FASTDDS_BUILTIN_TRANSPORTS',
                 'RMW_FASTRTPS_USE_QOS_FROM_XML', 'ROS_DISCOVERY_SERVER',
                 'FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')


def udp_only_xml(own: str, peers: Sequence[str], max_participants: int) -> str:
    """A Fast DDS profile for a participant with address ``own``: UDPv4 only on that
    interface, unicast discovery to ``peers`` (the ports of the first
    ``max_participants`` participants at each), no multicast, socket buffers of
    :data:`SOCKET_BUFFER_BYTES`."""
    if not isinstance(max_participants, int) or max_participants < 1:
        raise ValueError(f'max_participants must be a positive int, got {max_participants!r}')

    def locator(address):
        return f'<locator><udpv4><address>{address}</address></udpv4></locator>'
    peer_list = ''.join(locator(p) for p in peers)
    return f'''<?xml version="1.0" encoding="UTF-8"?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>rail_udp</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>{own}</address></interfaceWhiteList>
      <maxInitialPeersRange>{max_participants}</maxInitialPeersRange>
      <sendBufferSize>{SOCKET_BUFFER_BYTES}</sendBufferSize>
      <receiveBufferSize>{SOCKET_BUFFER_BYTES}</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="rail_udp" is_default_profile="true">
    <rtps>
      <useBuiltinTransports>false</useBuiltinTransports>
      <userTransports><transport_id>rail_udp</transport_id></userTransports>
      <defaultUnicastLocatorList>{locator(own)}</defaultUnicastLocatorList>
      <builtin>
        <metatrafficUnicastLocatorList>{locator(own)}</metatrafficUnicastLocatorList>
        <initialPeersList>{peer_list}</initialPeersList>
      </builtin>
    </rtps>
  </participant>
</profiles>
'''


def udp_only_env(env: Dict[str, str], own: str, peers: Sequence[str], path: Path,
                 max_participants: int) -> Dict[str, str]:
    """``env`` for a process whose participant talks UDPv4 only (:func:`udp_only_xml`,
    written to ``path`` unless it is there), discovery range SUBNET, Fast DDS, and none
    of :data:`ENV_OVERRIDES`."""
    path = Path(path)
    if not path.is_file():
        path.write_text(udp_only_xml(own, peers, max_participants))
    out = {k: v for k, v in env.items() if k not in ENV_OVERRIDES}
    out.update({'FASTRTPS_DEFAULT_PROFILES_FILE': str(path),
                'FASTDDS_DEFAULT_PROFILES_FILE': str(path),
                'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
                'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'})
    return out


#: Participants on this host a loopback profile's discovery announcements reach (Fast DDS's
#: port range on 127.0.0.1): the launcher's five and as many of other processes.
LOOPBACK_PARTICIPANTS = 16


def local_udp_env(env: Dict[str, str], directory: Path) -> Dict[str, str]:
    """``env`` for a process on this host whose participant talks UDPv4 only, never shared
    memory: a reader that may stall (the live view, the recorder). With
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (the launcher's default) a profile on
    127.0.0.1 with unicast discovery there keeps the traffic on this host, as LOCALHOST
    does; with another range, that range's discovery over UDPv4 only
    (``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``)."""
    if env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST') == 'LOCALHOST':
        return udp_only_env(env, '127.0.0.1', ['127.0.0.1'],
                            Path(directory) / 'fastdds_loopback.xml', LOOPBACK_PARTICIPANTS)
    return {**env, 'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}
