"""The wire format shared by every daemon and client.

Streams are ZeroMQ multipart messages ``[topic, header, data, big0, ...]``:
the header is a msgpack map describing every array by name, dtype and shape;
the arrays travel as their raw C-order bytes (no pickle anywhere). The small
ones (at most ``PACK_BYTES`` each, every array of a ReSkin batch) are packed
one after the other in the one ``data`` frame, each starting at a multiple
of 8 bytes; a bigger one (a camera frame) has a frame of its own after it.
Commands and replies are single msgpack frames. Every message carries its
version (``STREAM_VERSION``, ``PROTOCOL_VERSION``); a mismatch is a clear
error, never a guess.
"""

from __future__ import annotations

import reprlib
import struct
import threading
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import msgpack
import numpy as np

PROTOCOL_VERSION = 1   # command requests and replies
# Stream messages. 2: the small arrays packed in one data frame (1, until 2026-12-15: a frame
# each; ZeroMQ's cost is per frame, and a ReSkin reading had six).
STREAM_VERSION = 2
PACK_BYTES = 65536     # an array of at most this many bytes travels in the data frame
_ALIGN = 8             # each array in the data frame starts at a multiple of this (the widest dtype)

# Error codes of command replies (see docs/architecture.md).
BAD_REQUEST = "bad_request"
VERSION_MISMATCH = "version_mismatch"
UNKNOWN_COMMAND = "unknown_command"
BAD_ARGUMENT = "bad_argument"
BUSY = "busy"
REFUSED = "refused"
DEVICE_ERROR = "device_error"
TIMEOUT = "timeout"
INTERNAL = "internal"

# Limits of a command request, checked before anything uses it (docs/architecture.md).
MAX_REQUEST_BYTES = 64 * 1024   # a move is ~60 bytes; a delta move with 6 floats ~100
MAX_DEPTH = 8                   # nesting of lists/maps inside a request
MAX_NAME_CHARS = 128            # a command name, a request id, an argument name
MAX_STREAM_DEPTH = 8            # nesting inside a stream header (its fields: health maps and the like)
MAX_ARRAY_DIMS = 8

# dtypes allowed on the wire: plain numbers only, so a header can't make us build objects.
_WIRE_DTYPES = {"|b1", "|i1", "|u1", "<i2", "<u2", "<i4", "<u4", "<i8", "<u8", "<f4", "<f8"}
_WIRE_NAME = {np.dtype(dt): dt for dt in _WIRE_DTYPES}   # dtype -> its name: a look-up, not .str's formatting


class ProtocolError(Exception):
    """A message that can't be decoded: malformed, wrong version, bad arrays."""

    def __init__(self, message: str, code: str = BAD_REQUEST):
        super().__init__(message)
        self.code = code


_brief = reprlib.Repr()
_brief.maxlevel, _brief.maxstring, _brief.maxother = 3, 40, 40
_brief.maxlist = _brief.maxtuple = _brief.maxdict = 6


def brief(value: Any) -> str:
    """A short repr for error messages: never echoes unbounded input (size or depth)."""
    try:
        return _brief.repr(value)
    except Exception:  # a repr that fails is a value we can't show, not a reason to fail
        return f"<{type(value).__name__}>"


def clip(text: str, limit: int = 200) -> str:
    """``text`` cut to ``limit`` characters, for messages that may carry someone else's words."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


_packers = threading.local()   # a Packer per thread (they are not thread-safe): packb makes one per call


def _pack(obj: Any) -> bytes:
    try:
        packer = _packers.packer
    except AttributeError:
        packer = _packers.packer = msgpack.Packer(use_bin_type=True)
    return packer.pack(obj)   # resets itself, also after a failure


def _unpack(data: bytes, what: str) -> Any:
    try:
        return msgpack.unpackb(data, raw=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises several unrelated types
        raise ProtocolError(f"{what}: not valid msgpack ({exc.__class__.__name__}: {exc})") from None


def check_version(header: dict, what: str, version: int = PROTOCOL_VERSION) -> None:
    v = header.get("v")
    if v != version:
        raise ProtocolError(
            f"{what}: protocol version {v!r}, this side speaks {version}"
            " (update singulate on both machines)",
            VERSION_MISMATCH,
        )


@dataclass
class StreamMessage:
    """One message of a PUB/SUB stream."""

    topic: str
    src: str
    seq: int
    t_mono: float
    t_wall: float
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    fields: dict[str, Any] = field(default_factory=dict)

    def encode(self) -> list[bytes]:
        return encode_stream(self.topic, self.src, self.seq, self.t_mono, self.t_wall, self.arrays, self.fields)

    @classmethod
    def decode(cls, frames: list[bytes]) -> "StreamMessage":
        """The message in ``frames``; any bytes that aren't one raise ``ProtocolError`` (nothing else)."""
        try:
            return cls._decode(frames)
        except ProtocolError:
            raise
        except Exception as exc:  # a case the checks below did not foresee: still the message's fault
            raise ProtocolError(f"stream message not decodable: {exc.__class__.__name__}: {clip(str(exc))}") from None

    @classmethod
    def _decode(cls, frames: list[bytes]) -> "StreamMessage":
        if len(frames) < 2:
            raise ProtocolError(f"stream message has {len(frames)} frame(s), needs topic and header")
        try:
            topic = bytes(frames[0]).decode("utf-8")
        except UnicodeDecodeError:
            raise ProtocolError(f"stream topic {brief(bytes(frames[0]))} is not UTF-8") from None
        what = f"stream {brief(topic)}"
        header = _unpack(bytes(frames[1]), f"{what} header")
        if not isinstance(header, dict):
            raise ProtocolError(f"{what}: header is not a map")
        check_version(header, what, STREAM_VERSION)
        check_plain(header, f"{what} header", MAX_STREAM_DEPTH)
        try:
            specs = header["arrays"]
            src, seq = str(header["src"]), int(header["seq"])
            t_mono, t_wall = float(header["t_mono"]), float(header["t_wall"])
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise ProtocolError(f"{what}: header lacks or garbles {clip(str(exc))}") from None
        if not isinstance(specs, list):
            raise ProtocolError(f"{what}: header's arrays is not a list")
        if len(frames) < 3:
            raise ProtocolError(f"{what}: no data frame after the header")
        data, big = frames[2], frames[3:]
        data = data if isinstance(data, (bytes, memoryview)) else bytes(data)
        specs = [_array_spec(spec, what) for spec in specs]
        sizes = [_nbytes(dtype, shape) for _, dtype, shape in specs]
        packed = sum(-(-n // _ALIGN) * _ALIGN for n in sizes if n <= PACK_BYTES)
        n_big = sum(n > PACK_BYTES for n in sizes)
        if len(data) != packed or len(big) != n_big:
            raise ProtocolError(
                f"{what}: header describes {len(specs)} arrays, {packed} bytes packed and {n_big} big;"
                f" message carries a data frame of {len(data)} bytes and {len(big)} more frame(s)"
            )
        arrays, at, big = {}, 0, iter(big)
        for (name, dtype, shape), n in zip(specs, sizes):
            if n <= PACK_BYTES:
                arrays[name] = np.frombuffer(data, dtype, n // dtype.itemsize, at).reshape(shape)
                at += -(-n // _ALIGN) * _ALIGN
                continue
            buf = next(big)
            raw = buf if isinstance(buf, (bytes, memoryview)) else bytes(buf)
            if len(raw) != n:
                raise ProtocolError(f"{what}: array {brief(name)} {shape} {dtype.str} needs {n} bytes, got {len(raw)}")
            arrays[name] = np.frombuffer(raw, dtype=dtype).reshape(shape)
        fields = header.get("fields") or {}
        if not isinstance(fields, dict):
            raise ProtocolError(f"{what}: fields is not a map")
        return cls(topic, src, seq, t_mono, t_wall, arrays, fields)


class Layout(NamedTuple):
    """How arrays of given ``(name, dtype, shape)`` specs travel: the header entry ``"arrays":
    [{"name", "dtype", "shape"}, ...]`` packed (key and value), the zero bytes after each small
    array (empty when none has any) and the data frame's size."""

    specs: tuple
    packed_specs: bytes
    pads: tuple
    data_bytes: int


class Packed(NamedTuple):
    """Small arrays already laid out as a stream's data frame (``layout(specs)``'s padding and size):
    what a publisher gives ``encode_stream`` instead of the arrays when it has their bytes at hand."""

    layout: Layout
    data: bytes


def encode_stream(topic: str, src: str, seq: int, t_mono: float, t_wall: float,
                  arrays: dict[str, np.ndarray] | Packed, fields: dict[str, Any] | bytes) -> list:
    """A stream message's frames ``[topic, header, data, big0, ...]`` (what ``StreamMessage.encode`` gives).

    A publisher calls it for every batch (400 times a second for the ReSkin), so
    what is the same from one batch to the next is worked out once and kept: the
    array descriptions and the data frame's padding (``layout``), the header's
    first entries. ``fields`` is a dict, or the bytes of a msgpack map a publisher
    already has (``reskin.wire``: the fields of a one-reading batch).
    """
    if type(arrays) is Packed:
        kept, data, big = arrays.layout, arrays.data, ()
        if len(data) != kept.data_bytes:
            raise ProtocolError(f"packed arrays of {len(data)} bytes, their layout has {kept.data_bytes}")
    else:
        kept, data, big = _encode_arrays(arrays)
    # The header map, written entry by entry: msgpack's packing of the whole map cost more
    # than the rest of a ReSkin reading's message (issue 9). The same map (tests/test_protocol.py).
    seq = int(seq)
    start = _head_starts.get(src) or _head_start(src)
    if 0 <= seq < 1 << 64:
        head = start + _SEQ_TIMES.pack(0xCF, seq, _T_MONO, 0xCB, t_mono, _T_WALL, 0xCB, t_wall)
    else:   # a negative seq (never a publisher's): msgpack's own int
        head = start + _pack(seq) + _T_MONO + _F64.pack(0xCB, t_mono) + _T_WALL + _F64.pack(0xCB, t_wall)
    return [topic.encode(), b"".join((head, _FIELDS_KEY, fields if type(fields) is bytes else _pack(fields),
                                      kept.packed_specs)), data, *big]


# A stream header is a msgpack map of 7 entries: v, src, seq, t_mono, t_wall, fields and arrays
# (the layout's packed_specs). seq goes as a uint64 (0xCF), the times as float64s (0xCB).
_SEQ_TIMES, _F64 = struct.Struct(">BQ7sBd7sBd"), struct.Struct(">Bd")
_T_MONO, _T_WALL, _FIELDS_KEY = b"\xa6t_mono", b"\xa6t_wall", b"\xa6fields"
_head_starts: dict[str, bytes] = {}


def _head_start(src: str) -> bytes:
    """The header's bytes up to seq's value: the map's size, v, src and seq's key (kept per source)."""
    start = _head_starts.get(src)
    if start is None:
        start = b"\x87" + _pack("v") + _pack(STREAM_VERSION) + _pack("src") + _pack(src) + _pack("seq")
        if len(_head_starts) >= _LAYOUTS_KEPT:   # bounded, as the layouts
            _head_starts.clear()
        _head_starts[src] = start
    return start


def _encode_arrays(arrays: dict) -> tuple[Layout, bytes, list]:
    """The layout of ``arrays``, their data frame and the big ones' buffers."""
    specs, small, big = [], [], []
    for name, arr in arrays.items():
        a = arr if isinstance(arr, np.ndarray) else np.asarray(arr)
        dt = _WIRE_NAME.get(a.dtype)
        if dt is None:
            if a.dtype.byteorder == ">":       # travels little-endian
                a = a.astype(a.dtype.newbyteorder("<"))
                dt = _WIRE_NAME.get(a.dtype)
            if dt is None:
                raise ProtocolError(f"array {name!r}: dtype {a.dtype.str} can't go on the wire")
        specs.append((name, dt, a.shape))
        # a small array is copied out (C order, whatever its strides) into the data frame;
        # a big one is sent from its own memory
        if a.nbytes <= PACK_BYTES:
            small.append(a.tobytes())
        else:
            big.append(np.ascontiguousarray(a).data.cast("B"))
    kept = layout(tuple(specs))
    if kept.pads:   # each array padded to a multiple of _ALIGN bytes
        small = [part for b, pad in zip(small, kept.pads) for part in (b, pad) if part]
    return kept, b"".join(small), big


_LAYOUTS_KEPT = 64
_layouts: dict[tuple, Layout] = {}


def layout(specs: tuple) -> Layout:
    """The ``Layout`` of arrays with these ``(name, wire dtype, shape)`` specs (kept: the same
    from one batch to the next)."""
    kept = _layouts.get(specs)
    if kept is None:
        packed = _pack("arrays") + _pack([{"name": n, "dtype": dt, "shape": list(shape)} for n, dt, shape in specs])
        sizes = [_nbytes(np.dtype(dt), shape) for _, dt, shape in specs]
        pads = tuple(b"\0" * (-n % _ALIGN) for n in sizes if n <= PACK_BYTES)
        data_bytes = sum(n + len(pad) for n, pad in zip((n for n in sizes if n <= PACK_BYTES), pads))
        kept = Layout(specs, packed, pads if any(pads) else (), data_bytes)
        if len(_layouts) >= _LAYOUTS_KEPT:   # bounded: shapes that vary (batch sizes) come and go
            _layouts.clear()
        _layouts[specs] = kept
    return kept


def _nbytes(dtype: np.dtype, shape: tuple[int, ...]) -> int:
    n = dtype.itemsize
    for k in shape:
        n *= k  # Python ints: no overflow
    return n


def _array_spec(spec: Any, what: str) -> tuple[str, np.dtype, tuple[int, ...]]:
    """``(name, dtype, shape)`` of one entry of a header's ``arrays``, checked."""
    if not isinstance(spec, dict):
        raise ProtocolError(f"{what}: array description {brief(spec)} is not a map")
    name, dt, shape = spec.get("name"), spec.get("dtype"), spec.get("shape")
    if not isinstance(name, str):
        raise ProtocolError(f"{what}: array name {brief(name)} is not a string")
    if not isinstance(dt, str) or dt not in _WIRE_DTYPES:
        raise ProtocolError(f"{what}: array {brief(name)} has dtype {brief(dt)}")
    if (not isinstance(shape, list) or len(shape) > MAX_ARRAY_DIMS
            or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape)):
        raise ProtocolError(f"{what}: array {brief(name)} has shape {brief(shape)}"
                            f" (a list of at most {MAX_ARRAY_DIMS} sizes >= 0)")
    return name, np.dtype(dt), tuple(shape)


def encode_request(req_id: str, cmd: str, args: dict) -> bytes:
    return _pack({"v": PROTOCOL_VERSION, "id": req_id, "cmd": cmd, "args": args})


_PLAIN = (type(None), bool, int, float, str, bytes)


def check_plain(value: Any, what: str, max_depth: int = MAX_DEPTH) -> None:
    """Raise ProtocolError unless ``value`` is plain data: numbers, strings, bytes, None,
    and lists / str-keyed maps of them at most ``max_depth`` deep. Iterative: no depth kills it."""
    stack = [(value, 0, what)]
    while stack:
        v, depth, where = stack.pop()
        if isinstance(v, _PLAIN):
            continue
        if depth >= max_depth:
            raise ProtocolError(f"{where}: nested deeper than {max_depth} levels")
        if isinstance(v, (list, tuple)):
            stack.extend((item, depth + 1, f"{where}[{i}]") for i, item in enumerate(v))
        elif isinstance(v, dict):
            for k, item in v.items():
                if not isinstance(k, str):
                    raise ProtocolError(f"{where}: key {brief(k)} ({type(k).__name__}) is not a string")
                stack.append((item, depth + 1, f"{where}[{brief(k)}]"))
        else:
            raise ProtocolError(f"{where}: a {type(v).__name__} is not a plain value")


def decode_request(data: bytes) -> dict:
    """Decode and check a command request: ``{"v", "id": str, "cmd": str, "args": {str: plain}}``.

    Untrusted bytes: the size is capped before decoding, the shape, key types
    and depth are checked before anything uses them; every failure is a
    ``ProtocolError`` whose message is bounded.
    """
    if len(data) > MAX_REQUEST_BYTES:
        raise ProtocolError(f"command request of {len(data):,} bytes is over the {MAX_REQUEST_BYTES:,}-byte cap")
    req = _unpack(data, "command request")
    if not isinstance(req, dict):
        raise ProtocolError("command request is not a map")
    check_version(req, "command request")
    cmd, req_id = req.get("cmd"), req.get("id", "")
    if not isinstance(cmd, str) or not 0 < len(cmd) <= MAX_NAME_CHARS:
        raise ProtocolError(f"command request has no 'cmd' string (got {brief(cmd)})")
    if not isinstance(req_id, (str, int)) or isinstance(req_id, bool) or len(str(req_id)) > MAX_NAME_CHARS:
        raise ProtocolError(f"command request 'id' must be a string of at most {MAX_NAME_CHARS} characters")
    args = req.get("args", {})
    if args is None:
        args = {}
    if not isinstance(args, dict):
        raise ProtocolError("command request 'args' is not a map")
    check_plain(args, f"{cmd}: args")
    if any(len(k) > MAX_NAME_CHARS for k in args):
        raise ProtocolError(f"{cmd}: an argument name is longer than {MAX_NAME_CHARS} characters")
    return {"v": req["v"], "id": str(req_id), "cmd": cmd, "args": args}


def encode_reply(req_id: str, result: Any = None, error: tuple[str, str] | None = None) -> bytes:
    msg: dict[str, Any] = {"v": PROTOCOL_VERSION, "id": req_id}
    if error is None:
        msg.update(ok=True, result=result if result is not None else {})
    else:
        msg.update(ok=False, error={"code": error[0], "message": error[1]})
    return _pack(msg)


def decode_reply(data: bytes) -> dict:
    rep = _unpack(data, "command reply")
    if not isinstance(rep, dict) or "ok" not in rep:
        raise ProtocolError("command reply is not a map with 'ok'")
    check_version(rep, "command reply")
    return rep


def to_jsonable(obj: Any) -> Any:
    """Arrays and numpy scalars as plain lists/numbers, for --json output."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, bytes):
        return obj.hex()
    return obj
