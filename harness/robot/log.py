"""One MCAP file per robot episode: camera frames as JPEG in Foxglove's
`foxglove.CompressedImage` schema (Foxglove shows them as images), and JSON channels for
joints, commands, rewards, classifier outputs, timing and safety events; the export
manifest rides along as metadata.

Crash tolerance: chunks are small (64 KiB by default, a few seconds of a 10 Hz episode) and
the file is flushed to the OS after every message, so a logger killed at any moment leaves
every complete chunk on disk; `recover` copies them into a well-formed file.
"""

from __future__ import annotations

import base64
import json
import pathlib
from typing import Iterator

import cv2
import numpy as np
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer


def _image_jsonschema(title: str, **fields) -> dict:
    """A Foxglove image schema, JSON-encoded (bytes as base64, as Foxglove reads JSON
    schemas): stamp, frame id and data, plus `fields` ({name: JSON type})."""
    return {"title": title, "type": "object", "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"},
                                                       "nsec": {"type": "integer"}}},
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        **{k: {"type": t} for k, t in fields.items()}}}


IMAGE_SCHEMA = "foxglove.CompressedImage"
_IMAGE_JSONSCHEMA = _image_jsonschema(IMAGE_SCHEMA, format="string")
RAW_SCHEMA = "foxglove.RawImage"
_RAW_JSONSCHEMA = _image_jsonschema(RAW_SCHEMA, width="integer", height="integer",
                                    encoding="string", step="integer")
# the JSON channels and what each message holds (documented in PROTOCOL.md, "Logs")
TOPICS = ("/joints", "/command", "/reward", "/classifier", "/timing", "/safety", "/episode",
          "/obs", "/transition", "/pickup")
LIBRARY = "reboot-harness robot log"


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if np.isfinite(v) else str(v)  # JSON has no NaN / inf: "nan", "inf"
    if isinstance(x, np.integer):
        return int(x)
    return x


class EpisodeLog:
    """Write one episode; `close()` (or the context manager) finishes the file's summary.
    Times are nanoseconds (the runner's monotonic clock mapped to wall time)."""

    def __init__(self, path, metadata: dict | None = None, chunk_bytes: int = 64 << 10,
                 jpeg_quality: int = 90):
        self.path = pathlib.Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._w = Writer(self._file, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        self._w.start(profile="", library=LIBRARY)
        self._quality = int(jpeg_quality)
        self._image_schema = self._w.register_schema(
            IMAGE_SCHEMA, "jsonschema", json.dumps(_IMAGE_JSONSCHEMA).encode())
        self._raw_schema = self._w.register_schema(
            RAW_SCHEMA, "jsonschema", json.dumps(_RAW_JSONSCHEMA).encode())
        self._json_schema = self._w.register_schema(
            "reboot.Record", "jsonschema", json.dumps({"type": "object"}).encode())
        self._channels: dict[str, int] = {}
        self._seq = 0
        self.messages = 0
        for name, value in (metadata or {}).items():
            self._w.add_metadata(name, {"json": json.dumps(_jsonable(value))})
        self._file.flush()

    def _channel(self, topic: str, schema: int) -> int:
        if topic not in self._channels:
            self._channels[topic] = self._w.register_channel(topic, "json", schema)
        return self._channels[topic]

    def _add(self, topic: str, schema: int, t_ns: int, payload: dict) -> None:
        data = json.dumps(_jsonable(payload)).encode()
        self._w.add_message(self._channel(topic, schema), log_time=int(t_ns), data=data,
                            publish_time=int(t_ns), sequence=self._seq)
        self._seq += 1
        self.messages += 1
        self._file.flush()  # a finished chunk reaches the OS now, not at close

    def image(self, camera: str, t_ns: int, rgb: np.ndarray) -> None:
        """An RGB uint8 frame [H, W, 3] -> /camera/<camera> as JPEG."""
        ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]),
                               [cv2.IMWRITE_JPEG_QUALITY, self._quality])
        if not ok:
            raise ValueError(f"camera {camera!r}: frame of shape {rgb.shape} not encodable")
        sec, nsec = divmod(int(t_ns), 1_000_000_000)
        self._add(f"/camera/{camera}", self._image_schema, t_ns,
                  {"timestamp": {"sec": sec, "nsec": nsec}, "frame_id": camera,
                   "data": base64.b64encode(jpg.tobytes()).decode(), "format": "jpeg"})

    def raw_image(self, camera: str, t_ns: int, rgb: np.ndarray) -> None:
        """An RGB uint8 frame [H, W, 3] -> /raw/<camera>, lossless (the exact pixels a
        network saw; `reboot logs to-buffer` reads these)."""
        rgb = np.ascontiguousarray(rgb, np.uint8)
        h, w = rgb.shape[:2]
        sec, nsec = divmod(int(t_ns), 1_000_000_000)
        self._add(f"/raw/{camera}", self._raw_schema, t_ns,
                  {"timestamp": {"sec": sec, "nsec": nsec}, "frame_id": camera, "width": w,
                   "height": h, "encoding": "rgb8", "step": 3 * w,
                   "data": base64.b64encode(rgb.tobytes()).decode()})

    def record(self, topic: str, t_ns: int, payload: dict) -> None:
        if topic not in TOPICS:
            raise ValueError(f"topic {topic!r}: allowed {', '.join(TOPICS)} (or image())")
        self._add(topic, self._json_schema, t_ns, payload)

    def close(self) -> pathlib.Path:
        if not self._file.closed:
            self._w.finish()
            self._file.close()
        return self.path

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read(path) -> Iterator[tuple[str, int, dict]]:
    """(topic, log_time ns, decoded message) of a finished file, in log-time order."""
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
            yield channel.topic, message.log_time, json.loads(message.data)


def metadata(path) -> dict:
    with open(path, "rb") as f:
        return {m.name: json.loads(m.metadata["json"]) for m in make_reader(f).iter_metadata()}


def decode_image(msg: dict) -> np.ndarray:
    """A CompressedImage message -> RGB uint8 [H, W, 3]."""
    buf = np.frombuffer(base64.b64decode(msg["data"]), np.uint8)
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1]


def decode_raw(msg: dict) -> np.ndarray:
    """A RawImage message (rgb8) -> RGB uint8 [H, W, 3]."""
    if msg.get("encoding") != "rgb8":
        raise ValueError(f"raw image encoding {msg.get('encoding')!r}: allowed rgb8")
    buf = np.frombuffer(base64.b64decode(msg["data"]), np.uint8)
    return buf.reshape(int(msg["height"]), int(msg["width"]), 3)


MCAP_MAGIC = b"\x89MCAP0\r\n"  # the first 8 bytes of every MCAP file (its spec)


def recover(path, out=None) -> tuple[pathlib.Path, int]:
    """Salvage a file whose writer died (no summary, maybe a torn last record): every schema,
    channel, metadata record and message of every complete chunk goes into `out` (default
    `<name>.recovered.mcap`), a well-formed file. -> (out, messages salvaged)."""
    path = pathlib.Path(path)
    out = pathlib.Path(out) if out else path.with_suffix(".recovered.mcap")
    with open(path, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise ValueError(f"{path}: not an MCAP file (it does not start with MCAP's magic "
                             "bytes)")
    schemas, channels, n = {}, {}, 0
    with open(path, "rb") as f, open(out, "wb") as g:
        w = Writer(g, compression=CompressionType.ZSTD)
        w.start(profile="", library=LIBRARY + " (recovered)")
        try:
            for rec in StreamReader(f).records:
                if isinstance(rec, Schema) and rec.id not in schemas:
                    schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel) and rec.id not in channels:
                    channels[rec.id] = w.register_channel(rec.topic, rec.message_encoding,
                                                          schemas.get(rec.schema_id, 0))
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, rec.metadata)
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    w.add_message(channels[rec.channel_id], rec.log_time, rec.data,
                                  rec.publish_time, rec.sequence)
                    n += 1
        except Exception:  # noqa: BLE001 - the torn tail ends the salvage; the reader
            pass  # raises McapError, EOFError or a decompressor's own error type there
        w.finish()
    return out, n
