"""The mini-Delta firmware's wire format: one protobuf message in a marked frame.

The firmware (nanopb 0.4.5, proto3) reads::

    message lin_actuator { int32 id = 1; repeated float joint_pos = 2; }

framed on the wire as ``0xA6 '~' '~'`` + payload + ``0xA7 '~' '~'`` and answers
the line ``~`` (``~\\r\\n``, Arduino's ``println``) once all six actuators have
converged; :class:`AckParser` reads those answers. The message is small enough to
encode by hand: field 1 is a varint (tag 0x08), field 2 is packed (proto3
default) so it is tag 0x12, a length, then float32 little-endian values.

Stroke values are metres. Twelve slots are sent; slots 6-11 are unused by the
gripper and padded with 0.03 as the original host code did.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

MESSAGE_ID = 1
N_ACTUATORS = 6
N_SLOTS = 12
PAD_VALUE = 0.03
STROKE_MIN_M = 0.0002
STROKE_MAX_M = 0.0998

START_MARKER = b"\xa6~~"
END_MARKER = b"\xa7~~"
ACK = b"~"
#: longest answer line kept while waiting for its end (the ack line is 3 bytes)
MAX_REPLY_LINE = 256
# The firmware's receive buffer is 128 bytes; no valid payload comes close.
MAX_PAYLOAD = 128

_TAG_ID = 0x08          # field 1, wire type 0 (varint)
_TAG_JOINT_POS = 0x12   # field 2, wire type 2 (length-delimited, packed)


class DeltaProtocolError(ValueError):
    """A payload or frame that is not a valid ``lin_actuator`` message."""


def clip_strokes(strokes: Sequence[float]) -> list[float]:
    """Clip actuator strokes (m) to the actuators' travel, 0.0002-0.0998 m.

    Raises
    ------
    DeltaProtocolError
        A stroke that is not a finite number (NaN would pass ``min``/``max``
        unclipped, an infinity would be clipped into a full stroke).
    """
    out = []
    for i, s in enumerate(strokes):
        v = float(s)
        if not math.isfinite(v):
            raise DeltaProtocolError(f"stroke {i} = {v!r} m is not finite")
        out.append(min(max(v, STROKE_MIN_M), STROKE_MAX_M))
    return out


def _varint(value: int) -> bytes:
    # int32 negatives are sign-extended to 64 bits on the wire (10 bytes).
    if value < 0:
        value += 1 << 64
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _read_varint(data: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(data):
            raise DeltaProtocolError(f"varint runs past the end of the payload at byte {pos}")
        byte = data[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise DeltaProtocolError(f"varint longer than 10 bytes ending at byte {pos}")


def _float_without_end_byte(value: float) -> bytes:
    """float32 LE bytes of ``value``, moved to the nearest float without 0xA7.

    The firmware's receiver drops a 0xA7 byte that is not followed by ``~~``
    (it takes it for a broken end marker), which would corrupt the message.
    Strokes of 0.0002-0.0998 m move by at most ~0.06 mm (when the third byte
    is 0xA7, around 0.0204 m), below the firmware's 0.8 mm threshold.
    """
    raw = struct.pack("<f", value)
    if END_MARKER[0] not in raw:
        return raw
    bits = struct.unpack("<I", raw)[0]
    k = max(i for i in range(4) if raw[i] == END_MARKER[0])
    if k == 3:
        raise DeltaProtocolError(f"cannot encode {value!r} without an 0xA7 byte")
    high = bits >> (8 * (k + 1)) << (8 * (k + 1))
    down = high | (0xA6 << (8 * k)) | ((1 << (8 * k)) - 1)   # ...A6 FF FF
    up = high | (0xA8 << (8 * k))                            # ...A8 00 00
    nearest = min((down, up), key=lambda c: abs(c - bits))
    return struct.pack("<I", nearest)


def encode_lin_actuator(strokes: Sequence[float], message_id: int = MESSAGE_ID) -> bytes:
    """Encode six actuator strokes (m) as the firmware's protobuf payload.

    Parameters
    ----------
    strokes : sequence of 6 floats
        Actuator strokes in metres; clipped to the actuators' travel. A value
        whose float32 bytes contain 0xA7 is moved to the nearest float
        without one (see
        ``_float_without_end_byte``) so the firmware's framing cannot break.
    message_id : int
        The ``id`` field; the gripper firmware expects 1.

    Returns
    -------
    bytes
        The serialized ``lin_actuator`` message (proto3: default id 0 omitted).
    """
    if len(strokes) != N_ACTUATORS:
        raise DeltaProtocolError(f"expected {N_ACTUATORS} strokes, got {len(strokes)}")
    values = clip_strokes(strokes) + [PAD_VALUE] * (N_SLOTS - N_ACTUATORS)
    packed = b"".join(_float_without_end_byte(v) for v in values)
    out = bytearray()
    if message_id != 0:  # proto3 omits fields at their default value
        out.append(_TAG_ID)
        out += _varint(message_id)
    out.append(_TAG_JOINT_POS)
    out += _varint(len(packed))
    out += packed
    return bytes(out)


@dataclass
class LinActuator:
    """A decoded ``lin_actuator`` message."""

    id: int = 0
    joint_pos: list[float] = field(default_factory=list)


def decode_lin_actuator(payload: bytes) -> LinActuator:
    """Decode a ``lin_actuator`` payload (packed or unpacked ``joint_pos``).

    Raises
    ------
    DeltaProtocolError
        On a truncated payload or a field this message does not have.
    """
    msg = LinActuator()
    pos = 0
    while pos < len(payload):
        key, pos = _read_varint(payload, pos)
        field_no, wire_type = key >> 3, key & 7
        if field_no == 1 and wire_type == 0:
            value, pos = _read_varint(payload, pos)
            msg.id = value - (1 << 64) if value >= 1 << 63 else value
        elif field_no == 2 and wire_type == 2:
            length, pos = _read_varint(payload, pos)
            if length % 4 or pos + length > len(payload):
                raise DeltaProtocolError(
                    f"joint_pos block of {length} bytes at byte {pos} is truncated or not float32s")
            msg.joint_pos += list(struct.unpack(f"<{length // 4}f", payload[pos:pos + length]))
            pos += length
        elif field_no == 2 and wire_type == 5:
            if pos + 4 > len(payload):
                raise DeltaProtocolError(f"joint_pos float at byte {pos} is truncated")
            msg.joint_pos.append(struct.unpack("<f", payload[pos:pos + 4])[0])
            pos += 4
        else:
            raise DeltaProtocolError(
                f"unexpected field {field_no} (wire type {wire_type}) at byte {pos}")
    return msg


def frame(payload: bytes) -> bytes:
    """Wrap a payload in the firmware's start and end markers."""
    return START_MARKER + payload + END_MARKER


def encode_command(strokes: Sequence[float]) -> bytes:
    """The bytes to write to the gripper to move its actuators to ``strokes`` (m)."""
    return frame(encode_lin_actuator(strokes))


class FrameParser:
    """Incremental parser of framed payloads from a byte stream.

    Used by the fake firmware in the tests and by tools that sniff the wire.
    Bytes outside frames, and frames longer than ``MAX_PAYLOAD``, are counted
    in ``skipped_bytes`` / ``bad_frames`` and dropped; complete frames are
    returned in order by :meth:`feed`.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.skipped_bytes = 0
        self.bad_frames = 0

    def feed(self, data: bytes) -> list[bytes]:
        """Add bytes; return the payloads of the frames they completed."""
        self._buf += data
        payloads = []
        while True:
            start = self._buf.find(START_MARKER)
            if start < 0:
                # Keep a possible partial start marker at the tail.
                keep = 0
                for k in range(len(START_MARKER) - 1, 0, -1):
                    if self._buf.endswith(START_MARKER[:k]):
                        keep = k
                        break
                self.skipped_bytes += len(self._buf) - keep
                del self._buf[:len(self._buf) - keep]
                return payloads
            self.skipped_bytes += start
            del self._buf[:start]
            end = self._buf.find(END_MARKER, len(START_MARKER))
            if end < 0:
                if len(self._buf) > len(START_MARKER) + MAX_PAYLOAD + len(END_MARKER):
                    self.bad_frames += 1
                    del self._buf[:len(START_MARKER)]
                    continue
                return payloads
            payload = bytes(self._buf[len(START_MARKER):end])
            del self._buf[:end + len(END_MARKER)]
            if len(payload) > MAX_PAYLOAD:
                self.bad_frames += 1
                continue
            payloads.append(payload)


class AckParser:
    """The firmware's answers on the serial line, read line by line.

    An acknowledgement is exactly the line ``~`` (ended by ``\\r\\n`` as the
    firmware's ``println`` sends it; a bare ``\\n`` is taken too). Any other
    line -- boot noise, debug text, ``~oops`` -- is garbage, counted in
    ``garbage_bytes``. A line longer than ``MAX_REPLY_LINE`` is garbage
    whatever ends it, so memory stays bounded on an endless stream.
    """

    def __init__(self) -> None:
        self._line = bytearray()
        self._overlong = False
        self.garbage_bytes = 0
        self.recent_garbage = bytearray()   # the first bytes of garbage since clear_recent()

    def feed(self, data: bytes) -> int:
        """Add received bytes; return how many ack lines they completed."""
        acks = 0
        start = 0
        while True:
            nl = data.find(b"\n", start)
            if nl < 0:
                self._extend(data[start:])
                return acks
            self._extend(data[start:nl])
            line, overlong = bytes(self._line), self._overlong
            self._line.clear()
            self._overlong = False
            if not overlong and line.removesuffix(b"\r") == ACK:
                acks += 1
            else:
                self._garbage(line + b"\n")
            start = nl + 1

    @property
    def pending_bytes(self) -> int:
        """Bytes of a line not yet ended."""
        return len(self._line)

    def reset(self) -> None:
        """Forget a partial line (the next byte starts a new one); it counts as garbage."""
        self._garbage(bytes(self._line))
        self._line.clear()
        self._overlong = False

    def clear_recent(self) -> None:
        self.recent_garbage.clear()

    def _extend(self, part: bytes) -> None:
        self._line += part
        if len(self._line) > MAX_REPLY_LINE:
            self._garbage(bytes(self._line))
            self._line.clear()
            self._overlong = True

    def _garbage(self, data: bytes) -> None:
        self.garbage_bytes += len(data)
        room = 32 - len(self.recent_garbage)
        if room > 0:
            self.recent_garbage += data[:room]
