"""A TCP relay between two hosts' routers that a test or a bench controls: it forwards bytes both
ways, counts them, and can cut the link (every connection dropped without a goodbye, new ones
refused by closing them at once) and restore it. TLS passes through it untouched.

    with LinkRelay(("127.0.0.1", base_port)) as relay:   # the robot dials relay.endpoint("tls")
        relay.cut(); ...; relay.restore()
        relay.bytes_up, relay.bytes_down                 # robot -> base, base -> robot
"""

from __future__ import annotations

import contextlib
import selectors
import socket
import threading

from stereogrid.runtime.bus import free_port


class LinkRelay:
    def __init__(self, target: tuple[str, int], *, listen_host: str = "127.0.0.1", port: int = 0):
        self.target = target
        self.port = port or free_port(listen_host)
        self._server = socket.create_server((listen_host, self.port), reuse_port=False)
        self._server.setblocking(False)
        self.listen_host = listen_host
        self._lock = threading.Lock()
        self._pairs: list[tuple[socket.socket, socket.socket]] = []
        self._up = True
        self._closed = False
        self.bytes_up = 0  # from the dialling side to the target
        self.bytes_down = 0
        self.cuts = 0
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._server, selectors.EVENT_READ, None)
        self._thread = threading.Thread(target=self._loop, name="link-relay", daemon=True)
        self._thread.start()

    def endpoint(self, protocol: str = "tcp") -> str:
        return f"{protocol}/{self.listen_host}:{self.port}"

    @property
    def up(self) -> bool:
        return self._up

    def cut(self) -> None:
        """Drop every connection (RST, no FIN) and refuse new ones until restore()."""
        with self._lock:
            self._up = False
            self.cuts += 1
            pairs, self._pairs = self._pairs, []
        for a, b in pairs:
            for s in (a, b):
                self._drop(s)

    def restore(self) -> None:
        with self._lock:
            self._up = True

    def _drop(self, s: socket.socket) -> None:
        with contextlib.suppress(KeyError, ValueError):
            self._selector.unregister(s)
        try:
            # a reset, as a pulled cable looks once the other side writes
            s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
            s.close()
        except OSError:
            pass

    def _accept(self) -> None:
        try:
            client, _ = self._server.accept()
        except (BlockingIOError, OSError):
            return
        if not self._up:
            self._drop(client)
            return
        try:
            upstream = socket.create_connection(self.target, timeout=2.0)
        except OSError:
            self._drop(client)
            return
        for s in (client, upstream):
            s.setblocking(False)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with self._lock:
            self._pairs.append((client, upstream))
        self._selector.register(client, selectors.EVENT_READ, (upstream, True))
        self._selector.register(upstream, selectors.EVENT_READ, (client, False))

    def _loop(self) -> None:
        while not self._closed:
            try:
                events = self._selector.select(0.1)
            except (OSError, ValueError):
                continue
            for key, _ in events:
                if key.data is None:
                    self._accept()
                    continue
                source = key.fileobj
                dest, up = key.data
                try:
                    data = source.recv(1 << 16)
                except BlockingIOError:
                    continue
                except OSError:
                    data = b""
                if not data:
                    self._close_pair(source)
                    continue
                try:
                    dest.setblocking(True)
                    dest.sendall(data)
                    dest.setblocking(False)
                except OSError:
                    self._close_pair(source)
                    continue
                with self._lock:
                    if up:
                        self.bytes_up += len(data)
                    else:
                        self.bytes_down += len(data)

    def _close_pair(self, s: socket.socket) -> None:
        with self._lock:
            pair = next((p for p in self._pairs if s in p), None)
            if pair is not None:
                self._pairs.remove(pair)
        for x in pair or (s,):
            with contextlib.suppress(KeyError, ValueError):
                self._selector.unregister(x)
            with contextlib.suppress(OSError):
                x.close()

    def close(self) -> None:
        self.cut()
        self._closed = True
        self._thread.join(2.0)
        with contextlib.suppress(KeyError, ValueError):
            self._selector.unregister(self._server)
        self._server.close()

    def __enter__(self) -> LinkRelay:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
