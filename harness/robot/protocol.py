"""The robot wire protocol: msgpack maps over ZeroMQ REQ/REP (PROTOCOL.md is the reference a
driver in another language implements).

Every message is a map with "v" (the protocol version); requests carry "op", replies "ok"
(and "error" when false). The client never blocks past its timeout: a reply that does not
come in time returns None and the socket is rebuilt (ZeroMQ's "lazy pirate" pattern), so a
stalled robot costs the runner one control period, not the process.
"""

from __future__ import annotations

from typing import Callable

import msgpack
import numpy as np
import zmq

VERSION = 1
OPS = ("hello", "observe", "command", "reset", "stop")


class ProtocolError(ValueError):
    """A message that is not a protocol-v1 map (the text says what was wrong)."""


def pack(msg: dict) -> bytes:
    return msgpack.packb({"v": VERSION, **msg}, use_bin_type=True)


def unpack(data: bytes, kind: str = "request", ops=OPS) -> dict:
    """bytes -> a checked message; `kind` "request" needs an "op" of `ops`, "reply" an
    "ok"."""
    try:
        msg = msgpack.unpackb(data, raw=False)
    except Exception as e:  # msgpack raises several types for bad bytes
        raise ProtocolError(f"not msgpack ({type(e).__name__})") from None
    if not isinstance(msg, dict):
        raise ProtocolError(f"expected a map, got {type(msg).__name__}")
    if msg.get("v") != VERSION:
        raise ProtocolError(f"v={msg.get('v')!r}: this side speaks protocol v{VERSION}")
    if kind == "request" and msg.get("op") not in ops:
        raise ProtocolError(f"op={msg.get('op')!r}: allowed {', '.join(ops)}")
    if kind == "reply" and not isinstance(msg.get("ok"), bool):
        raise ProtocolError("a reply needs ok: true | false")
    return msg


def frame_to_wire(rgb: np.ndarray, t_ns: int) -> dict:
    rgb = np.ascontiguousarray(rgb, np.uint8)
    return {"shape": list(rgb.shape), "rgb": rgb.tobytes(), "t_ns": int(t_ns)}


def frame_from_wire(f: dict) -> np.ndarray:
    shape = tuple(int(d) for d in f["shape"])
    if len(shape) != 3 or shape[2] != 3 or len(f["rgb"]) != int(np.prod(shape)):
        raise ProtocolError(f"frame shape {shape} does not match its {len(f['rgb'])} bytes")
    return np.frombuffer(f["rgb"], np.uint8).reshape(shape)


class Client:
    """REQ side with a deadline per request. `request` -> the reply map, or None when no
    reply came within `timeout_s` (the socket is then rebuilt)."""

    def __init__(self, address: str, timeout_s: float = 0.1, context=None):
        self.address, self.timeout_s = address, float(timeout_s)
        self._ctx = context or zmq.Context.instance()
        self._sock = None
        self.timeouts = 0
        self._connect()

    def _connect(self):
        if self._sock is not None:
            self._sock.close(linger=0)
        self._sock = self._ctx.socket(zmq.REQ)
        self._sock.setsockopt(zmq.LINGER, 0)
        try:
            self._sock.connect(self.address)
        except zmq.ZMQError as e:
            self._sock.close(linger=0)
            raise ValueError(f"robot address {self.address!r}: {e} (allowed a ZeroMQ "
                             "endpoint such as tcp://HOST:PORT)") from None

    def request(self, op: str, timeout_s: float | None = None, **fields) -> dict | None:
        self._sock.send(pack({"op": op, **fields}))
        wait = self.timeout_s if timeout_s is None else timeout_s
        if self._sock.poll(max(0, int(wait * 1000)), zmq.POLLIN):
            return unpack(self._sock.recv(), kind="reply")
        self.timeouts += 1
        self._connect()  # a REQ socket that missed its reply cannot send again
        return None

    def close(self):
        self._sock.close(linger=0)


def serve_once(sock, handler: Callable[[dict], dict], on_error=None, ops=OPS) -> bool:
    """Answer one waiting request on a REP socket: malformed or wrong-version messages get
    {"ok": false, "error": ...} and never reach `handler`. -> False when none was waiting."""
    if not sock.poll(0, zmq.POLLIN):
        return False
    data = sock.recv()
    try:
        reply = {"ok": True, **handler(unpack(data, ops=ops))}
    except ProtocolError as e:
        reply = {"ok": False, "error": f"protocol: {e}"}
        if on_error:
            on_error(str(e))
    except Exception as e:  # noqa: BLE001 - a server answers every request, come what may
        reply = {"ok": False, "error": f"{type(e).__name__}: {e}"}
        if on_error:
            on_error(str(e))
    sock.send(pack(reply))
    return True
