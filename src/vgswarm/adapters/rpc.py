"""A small msgpack-RPC client over TCP (the protocol Cosys-AirSim's rpclib server speaks).

Framing (https://github.com/msgpack-rpc/msgpack-rpc/blob/master/spec.md): a request is the
msgpack array ``[0, msgid, method, params]``, a response ``[1, msgid, error, result]``, a
notification ``[2, method, params]``. Messages are concatenated on the stream without any other
framing, so the reader feeds a streaming :class:`msgpack.Unpacker`.

:meth:`RpcClient.call` blocks for its response; :meth:`RpcClient.call_async` sends and returns
the message id at once (AirSim's ``move*`` calls answer only when the motion ends or is
superseded, which never happens while the simulation is paused). Responses that arrive for
other ids are kept until asked for with :meth:`RpcClient.result` or dropped by
:meth:`RpcClient.forget`.
"""

from __future__ import annotations

import socket
import time
from typing import Any

REQUEST, RESPONSE, NOTIFY = 0, 1, 2


class RpcError(RuntimeError):
    """The server answered with an error, or the connection failed or timed out."""


def _msgpack():
    try:
        import msgpack
    except ImportError as err:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            "the AirSim adapter needs msgpack: pip install 'vgswarm[airsim]'"
        ) from err
    return msgpack


def fix_strings(obj: Any) -> Any:
    """Undo the surrogate escapes the unpacker puts in non-UTF-8 ``str`` payloads.

    rpclib servers may send byte buffers (image data) as msgpack ``str``; the unpacker decodes
    them with ``surrogateescape`` and this turns such strings back into ``bytes``.
    """
    if isinstance(obj, str):
        try:
            obj.encode("utf-8")
        except UnicodeEncodeError:
            return obj.encode("utf-8", "surrogateescape")
        return obj
    if isinstance(obj, list):
        return [fix_strings(v) for v in obj]
    if isinstance(obj, dict):
        return {k: fix_strings(v) for k, v in obj.items()}
    return obj


class RpcClient:
    """A blocking msgpack-RPC client on one TCP connection."""

    def __init__(self, host: str = "127.0.0.1", port: int = 41451, timeout_s: float = 10.0):
        msgpack = _msgpack()
        self.address = (host, int(port))
        self.timeout_s = float(timeout_s)
        try:
            self._sock = socket.create_connection(self.address, timeout=self.timeout_s)
        except OSError as err:
            raise RpcError(f"cannot connect to msgpack-RPC server {host}:{port}: {err}") from None
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._packer = msgpack.Packer(use_bin_type=True)
        self._unpacker = msgpack.Unpacker(raw=False, unicode_errors="surrogateescape")
        self._next_id = 0
        self._done: dict[int, tuple[Any, Any]] = {}
        self._pending: set[int] = set()

    # ------------------------------------------------------------------ sending
    def call_async(self, method: str, *params: Any) -> int:
        """Send a request; return its message id without waiting for the answer."""
        msgid = self._next_id
        self._next_id = (self._next_id + 1) % (1 << 31)
        self._send([REQUEST, msgid, method, list(params)])
        self._pending.add(msgid)
        return msgid

    def notify(self, method: str, *params: Any) -> None:
        """Send a notification (no answer expected)."""
        self._send([NOTIFY, method, list(params)])

    def call(self, method: str, *params: Any, timeout_s: float | None = None) -> Any:
        """Send a request and return its result; raise :class:`RpcError` on a server error."""
        return self.result(self.call_async(method, *params), timeout_s=timeout_s, method=method)

    def result(self, msgid: int, timeout_s: float | None = None, method: str = "") -> Any:
        """Wait for the response to ``msgid`` and return its result."""
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        while msgid not in self._done:
            left = deadline - time.monotonic()
            if left <= 0:
                raise RpcError(f"no answer to {method or 'request'} #{msgid} in time")
            self._receive(left)
        error, result = self._done.pop(msgid)
        if error is not None:
            raise RpcError(f"{method or 'request'} #{msgid} failed on the server: {error!r}")
        return fix_strings(result)

    def forget(self) -> None:
        """Drop every answer received so far for asynchronous calls (read what is buffered)."""
        self._sock.setblocking(False)
        try:
            while True:
                chunk = self._sock.recv(1 << 16)
                if not chunk:
                    break
                self._feed(chunk)
        except (BlockingIOError, InterruptedError):
            pass
        finally:
            self._sock.settimeout(self.timeout_s)
        self._pending.difference_update(self._done)
        self._done.clear()

    def close(self) -> None:
        try:
            self._sock.close()
        except OSError:  # pragma: no cover
            pass

    def __enter__(self) -> RpcClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals
    def _send(self, message: list) -> None:
        try:
            self._sock.sendall(self._packer.pack(message))
        except OSError as err:
            raise RpcError(f"sending to {self.address}: {err}") from None

    def _receive(self, timeout_s: float) -> None:
        self._sock.settimeout(max(timeout_s, 1e-3))
        try:
            chunk = self._sock.recv(1 << 20)
        except TimeoutError:
            return
        except OSError as err:
            raise RpcError(f"receiving from {self.address}: {err}") from None
        finally:
            self._sock.settimeout(self.timeout_s)
        if not chunk:
            raise RpcError(f"the server at {self.address} closed the connection")
        self._feed(chunk)

    def _feed(self, chunk: bytes) -> None:
        self._unpacker.feed(chunk)
        for message in self._unpacker:
            if isinstance(message, list) and len(message) == 4 and message[0] == RESPONSE:
                _, msgid, error, result = message
                if msgid in self._pending:
                    self._pending.discard(msgid)
                    self._done[msgid] = (error, result)
            # Requests or notifications from the server are not part of the AirSim API: ignored.
