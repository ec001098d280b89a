"""The gripper's wire bytes match what protobuf itself encodes, and frames parse back."""

import struct

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from hw_daemons.delta import protocol as p


def _lin_actuator_class():
    """Build ``message lin_actuator { int32 id = 1; repeated float joint_pos = 2; }`` (proto3)."""
    fdp = descriptor_pb2.FileDescriptorProto(name="linear_actuator_test.proto", syntax="proto3",
                                             package="singulate_test")
    msg = fdp.message_type.add(name="lin_actuator")
    F = descriptor_pb2.FieldDescriptorProto
    msg.field.add(name="id", number=1, type=F.TYPE_INT32, label=F.LABEL_OPTIONAL)
    msg.field.add(name="joint_pos", number=2, type=F.TYPE_FLOAT, label=F.LABEL_REPEATED)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("singulate_test.lin_actuator"))


LinActuator = _lin_actuator_class()


def _reference_bytes(strokes):
    m = LinActuator(id=1)
    clipped = np.clip(strokes, p.STROKE_MIN_M, p.STROKE_MAX_M)
    m.joint_pos.extend([float(v) for v in clipped] + [p.PAD_VALUE] * 6)
    return m.SerializeToString()


@pytest.mark.parametrize("strokes", [
    [0.0304, 0.0319, 0.0319, 0.0364, 0.0319, 0.0319],
    [0.0, -1.0, 0.5, 0.0998, 0.0002, 0.05],          # clipped at both ends
    [0.01, 0.02, 0.03, 0.04, 0.06, 0.09],
])
def test_payload_matches_protobuf_library(strokes):
    assert p.encode_lin_actuator(strokes) == _reference_bytes(strokes)


def test_payload_layout_is_packed_twelve_slots_padded():
    payload = p.encode_lin_actuator([0.03] * 6)
    assert payload[:4] == bytes([0x08, 0x01, 0x12, 48])   # id=1, packed joint_pos of 12 floats
    values = struct.unpack("<12f", payload[4:])
    assert np.allclose(values[6:], 0.03)
    assert len(p.encode_command([0.03] * 6)) <= 71 + 6


def test_protobuf_library_parses_our_bytes():
    strokes = [0.011, 0.022, 0.033, 0.044, 0.055, 0.066]
    m = LinActuator.FromString(p.encode_lin_actuator(strokes))
    assert m.id == 1
    assert np.allclose(m.joint_pos[:6], strokes, atol=1e-7)
    assert np.allclose(m.joint_pos[6:], 0.03)


def test_frame_markers_wrap_payload():
    data = p.encode_command([0.03] * 6)
    assert data.startswith(b"\xa6~~") and data.endswith(b"\xa7~~")


def test_strokes_never_carry_the_end_marker_byte():
    # The firmware drops a 0xA7 byte that is not followed by "~~", so a stroke
    # whose float32 bytes hold 0xA7 would arrive corrupted.
    risky = struct.unpack("<f", bytes([0x00, 0x00, 0xA7, 0x3C]))[0]   # ~0.0204 m
    assert b"\xa7" in struct.pack("<f", risky)
    payload = p.encode_lin_actuator([risky] * 6)
    assert 0xA7 not in payload
    got = p.decode_lin_actuator(payload).joint_pos[:6]
    assert np.allclose(got, risky, atol=1e-4)      # far below the firmware's 0.8 mm threshold
    for s in np.linspace(p.STROKE_MIN_M, p.STROKE_MAX_M, 5001):
        assert 0xA7 not in p.encode_lin_actuator([s] * 6)


def test_decode_round_trip_and_errors():
    strokes = [0.02, 0.03, 0.04, 0.05, 0.06, 0.07]
    msg = p.decode_lin_actuator(p.encode_lin_actuator(strokes))
    assert msg.id == 1 and np.allclose(msg.joint_pos[:6], strokes, atol=1e-7)
    with pytest.raises(p.DeltaProtocolError, match="truncated"):
        p.decode_lin_actuator(p.encode_lin_actuator(strokes)[:-3])
    with pytest.raises(p.DeltaProtocolError, match="field 3"):
        p.decode_lin_actuator(b"\x18\x01")
    with pytest.raises(p.DeltaProtocolError, match="6 strokes"):
        p.encode_lin_actuator([0.03] * 5)


def test_frame_parser_resyncs_after_noise_and_split_reads():
    a = p.encode_command([0.02] * 6)
    b = p.encode_command([0.05] * 6)
    stream = b"noise\xa6~x" + a + b"\x00\x01" + b
    parser = p.FrameParser()
    payloads = []
    for i in range(0, len(stream), 7):          # arrives in small pieces
        payloads += parser.feed(stream[i:i + 7])
    assert payloads == [a[3:-3], b[3:-3]]
    assert parser.skipped_bytes == len(b"noise\xa6~x") + 2
