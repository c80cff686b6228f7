"""A minimal Foxglove WebSocket client (RFC 6455; the Foxglove WebSocket protocol).

Enough to check a live view (:mod:`rail_bringup.live`) without the Foxglove app: the
handshake offering the protocol's subprotocols (:data:`SUBPROTOCOLS`: ``foxglove.sdk.v1``,
which foxglove-sdk 0.30's server requires, and its former name ``foxglove.websocket.v1``,
the same messages), masked client frames, the server's text frames (JSON:
``serverInfo``, ``advertise``, ``status``...) and binary frames (``messageData``: opcode
0x01, u32 subscription id, u64 log time ns, payload; ``time``: 0x02, u64 ns),
``subscribe``. The tests and ``benchmarks/bench_live.py`` use it;
from the command line it prints what a server advertises and the first messages::

    python -m rail_bringup.live_client ws://127.0.0.1:8765 [--seconds 5]
"""
from __future__ import annotations

import argparse
import base64
import hashlib
import json
import os
import socket
import struct
import sys
import time
from typing import Dict, Iterable, List, Optional, Tuple
from urllib.parse import urlparse

__all__ = ['SUBPROTOCOLS', 'FoxgloveClient', 'main']

#: offered in this order; the server picks one (:attr:`FoxgloveClient.subprotocol`)
SUBPROTOCOLS = ('foxglove.sdk.v1', 'foxglove.websocket.v1')
_GUID = b'258EAFA5-E914-47DA-95CA-C5AB0DC85B11'
OP_TEXT, OP_BINARY, OP_CLOSE, OP_PING, OP_PONG = 0x1, 0x2, 0x8, 0x9, 0xA
MESSAGE_DATA, TIME = 0x01, 0x02


class FoxgloveClient:
    """One connection to a Foxglove WebSocket server at ``host:port``.

    :meth:`recv` returns the next message: ``('json', dict)`` for a text frame,
    ``('message', (subscription id, log time ns, payload bytes))`` for messageData,
    ``('time', ns)`` for the server's time, ``('binary', bytes)`` for another binary op;
    pings are answered, a close raises ConnectionError. The channels advertised and not unadvertised are kept in
    :attr:`channels` (by channel id), their topics in :attr:`advertised`.
    """

    def __init__(self, host: str, port: int, timeout_s: float = 10.0):
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buf = bytearray()
        self.channels: Dict[int, dict] = {}
        self.server_info: Optional[dict] = None
        #: every topic advertised on the connection (also those unadvertised since)
        self.advertised: set = set()
        #: {subscription id: channel id} of every subscribe sent
        self.subscriptions: Dict[int, int] = {}
        self._next_sub = 0
        self._handshake(host, port)

    def _handshake(self, host: str, port: int) -> None:
        key = base64.b64encode(os.urandom(16))
        self.sock.sendall(
            b'GET / HTTP/1.1\r\nHost: %s:%d\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n'
            b'Sec-WebSocket-Key: %s\r\nSec-WebSocket-Version: 13\r\n'
            b'Sec-WebSocket-Protocol: %s\r\n\r\n' % (host.encode(), port, key,
                                                    ', '.join(SUBPROTOCOLS).encode()))
        while b'\r\n\r\n' not in self._buf:
            self._fill()
        head, _, rest = bytes(self._buf).partition(b'\r\n\r\n')
        self._buf = bytearray(rest)
        lines = head.decode('latin-1').split('\r\n')
        if ' 101 ' not in lines[0] + ' ':
            raise ConnectionError(f'handshake refused: {lines[0]}')
        fields = {k.strip().lower(): v.strip() for k, _, v in
                  (line.partition(':') for line in lines[1:])}
        accept = base64.b64encode(hashlib.sha1(key + _GUID).digest()).decode()
        if fields.get('sec-websocket-accept') != accept:
            raise ConnectionError('handshake: wrong Sec-WebSocket-Accept')
        self.subprotocol = fields.get('sec-websocket-protocol')
        if self.subprotocol not in SUBPROTOCOLS:
            raise ConnectionError(f'handshake: subprotocol {self.subprotocol!r}, expected one '
                                  f'of {SUBPROTOCOLS}')

    def _fill(self) -> None:
        data = self.sock.recv(65536)
        if not data:
            raise ConnectionError('connection closed by the server')
        self._buf += data

    def _take(self, n: int) -> bytes:
        while len(self._buf) < n:
            self._fill()
        out = bytes(self._buf[:n])
        del self._buf[:n]
        return out

    def _send_frame(self, opcode: int, payload: bytes) -> None:
        n = len(payload)
        head = bytes([0x80 | opcode])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 65536:
            head += bytes([0x80 | 126]) + struct.pack('>H', n)
        else:
            head += bytes([0x80 | 127]) + struct.pack('>Q', n)
        mask = os.urandom(4)
        body = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(head + mask + body)

    def _recv_frame(self) -> Tuple[int, bytes]:
        """The next whole message (continuation frames joined): (opcode, payload)."""
        opcode, parts = None, []
        while True:
            b0, b1 = self._take(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack('>H', self._take(2))[0]
            elif n == 127:
                n = struct.unpack('>Q', self._take(8))[0]
            mask = self._take(4) if b1 & 0x80 else None
            payload = self._take(n)
            if mask:
                payload = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
            op = b0 & 0x0F
            if op >= 0x8:                                   # control frames, unfragmented
                if op == OP_PING:
                    self._send_frame(OP_PONG, payload)
                    continue
                if op == OP_CLOSE:
                    raise ConnectionError('the server closed the connection')
                continue
            opcode = op if op else opcode
            parts.append(payload)
            if b0 & 0x80:
                return opcode, b''.join(parts)

    def send_json(self, obj: dict) -> None:
        self._send_frame(OP_TEXT, json.dumps(obj).encode())

    def recv(self):
        opcode, payload = self._recv_frame()
        if opcode == OP_TEXT:
            msg = json.loads(payload)
            if msg.get('op') == 'serverInfo':
                self.server_info = msg
            elif msg.get('op') == 'advertise':
                self.channels.update({c['id']: c for c in msg.get('channels', [])})
                self.advertised.update(c['topic'] for c in msg.get('channels', []))
            elif msg.get('op') == 'unadvertise':
                for i in msg.get('channelIds', []):
                    self.channels.pop(i, None)
            return 'json', msg
        if payload[:1] == bytes([MESSAGE_DATA]) and len(payload) >= 13:
            sub, t_ns = struct.unpack_from('<IQ', payload, 1)
            return 'message', (sub, t_ns, payload[13:])
        if payload[:1] == bytes([TIME]) and len(payload) == 9:
            return 'time', struct.unpack_from('<Q', payload, 1)[0]
        return 'binary', payload

    def wait_for_channels(self, topics: Iterable[str], timeout_s: float = 10.0) -> Dict[str, dict]:
        """Receive until every one of ``topics`` is advertised; {topic: channel}. The
        messages received meanwhile are dropped. TimeoutError naming the missing ones."""
        want = set(topics)
        deadline = time.monotonic() + timeout_s
        while True:
            have = {c['topic']: c for c in self.channels.values()}
            if want <= set(have):
                return {t: have[t] for t in want}
            if time.monotonic() > deadline:
                raise TimeoutError(f'not advertised within {timeout_s:g} s: '
                                   f'{sorted(want - set(have))}')
            self.recv()

    def subscribe(self, channel_ids: Iterable[int]) -> Dict[int, int]:
        """Subscribe to channels; {subscription id: channel id} (ids 1, 2, ... over the
        connection)."""
        subs = {}
        for c in channel_ids:
            self._next_sub += 1
            subs[self._next_sub] = int(c)
            self.subscriptions[self._next_sub] = int(c)
        self.send_json({'op': 'subscribe', 'subscriptions': [
            {'id': s, 'channelId': c} for s, c in subs.items()]})
        return subs

    def close(self) -> None:
        try:
            self._send_frame(OP_CLOSE, struct.pack('>H', 1000))
        except OSError:
            pass
        self.sock.close()


def _address(url: str) -> Tuple[str, int]:
    u = urlparse(url if '://' in url else f'ws://{url}')
    if u.scheme != 'ws' or not u.hostname or not u.port:
        raise ValueError(f'{url}: expected ws://HOST:PORT')
    return u.hostname, u.port


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog='rail_bringup.live_client',
                                 description=__doc__.split('\n')[0])
    ap.add_argument('url', help='ws://HOST:PORT of the server')
    ap.add_argument('--seconds', type=float, default=5.0, help='how long to listen')
    args = ap.parse_args(argv)
    try:
        host, port = _address(args.url)
        client = FoxgloveClient(host, port)
    except (ValueError, OSError) as exc:
        ap.error(str(exc))
    counts: Dict[str, int] = {}
    try:
        end = time.monotonic() + args.seconds
        while time.monotonic() < end:
            try:
                kind, msg = client.recv()
            except socket.timeout:
                continue
            if kind == 'json' and msg.get('op') == 'advertise':
                new = [c['id'] for c in msg.get('channels', [])]
                client.subscribe(new)
                print('advertised: ' + ', '.join(sorted(c['topic'] for c in
                                                        client.channels.values())))
            elif kind == 'message':
                topic = client.channels[client.subscriptions[msg[0]]]['topic']
                counts[topic] = counts.get(topic, 0) + 1
                if counts[topic] == 1:
                    print(f'{topic}: {msg[2].decode(errors="replace")[:300]}')
    except ConnectionError as exc:
        print(f'rail_bringup.live_client: {exc}', file=sys.stderr)
    finally:
        client.close()
    print('messages: ' + ', '.join(f'{t} {n}' for t, n in sorted(counts.items())))
    return 0


if __name__ == '__main__':
    sys.exit(main())
