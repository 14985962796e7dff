import numpy as np
import pytest

from fast_warp import robot
from fast_warp.teleop.publisher import GARBAGE_KINDS, make_garbage
from fast_warp.teleop.schema import (
    ERROR_KINDS,
    HEADER,
    MAX_KEYPOINTS,
    SCHEMA_VERSION,
    Frame,
    SchemaError,
    decode,
    encode,
    message_size,
)


def _frame(k: int = 4, seed: int = 0) -> Frame:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    return Frame(
        root_pos=rng.normal(size=3).astype(np.float32),
        root_quat=(q / np.linalg.norm(q)).astype(np.float32),
        joint_pos=rng.normal(size=robot.NUM_JOINTS).astype(np.float32),
        keypoints=rng.normal(size=(k, 3)).astype(np.float32) if k else None,
        seq=2**40 + 7,
        timestamp_ns=-123456789,
        stream_id=0xDEADBEEF,
    )


@pytest.mark.parametrize("k", [0, 4, MAX_KEYPOINTS])
def test_round_trip(k):
    f = _frame(k)
    msg = encode(f)
    assert len(msg) == message_size(k) == HEADER.size + 4 * (36 + 3 * k) + 4
    assert msg[:4] == b"FWTF" and int.from_bytes(msg[4:6], "little") == SCHEMA_VERSION
    g = decode(msg)
    assert (g.seq, g.timestamp_ns, g.stream_id) == (f.seq, f.timestamp_ns, f.stream_id)
    for name in ("root_pos", "joint_pos"):
        np.testing.assert_array_equal(getattr(g, name), getattr(f, name))
    np.testing.assert_allclose(g.root_quat, f.root_quat, atol=1e-7)
    if k:
        np.testing.assert_array_equal(g.keypoints, f.keypoints)
    else:
        assert g.keypoints is None
    assert decode(memoryview(msg)).seq == f.seq and decode(bytearray(msg)).seq == f.seq


def test_encode_rejects_bad_shapes():
    f = _frame()
    with pytest.raises(ValueError):
        encode(Frame(f.root_pos, f.root_quat, f.joint_pos[:28]))
    with pytest.raises(ValueError):
        encode(Frame(f.root_pos, f.root_quat, f.joint_pos, np.zeros((MAX_KEYPOINTS + 1, 3))))


@pytest.mark.parametrize("kind", GARBAGE_KINDS)
def test_each_malformation_has_its_error(kind):
    valid = encode(_frame())
    rng = np.random.default_rng(1)
    for _ in range(20):
        with pytest.raises(SchemaError) as e:
            decode(make_garbage(kind, valid, rng))
        assert e.value.kind == kind


def test_specific_rejections():
    valid = bytearray(encode(_frame(0)))
    with pytest.raises(SchemaError, match="type"):
        decode(12345)
    with pytest.raises(SchemaError, match="short"):
        decode(b"")
    bad = bytearray(valid)
    bad[0:4] = b"XXXX"
    with pytest.raises(SchemaError, match="magic"):
        decode(bytes(bad))
    with pytest.raises(SchemaError, match="version"):
        decode(encode(_frame(0), version=SCHEMA_VERSION + 1))
    bad = bytearray(valid)
    bad[6:8] = (MAX_KEYPOINTS + 1).to_bytes(2, "little")  # claims more key points than allowed
    with pytest.raises(SchemaError, match="length"):
        decode(bytes(bad))
    f = _frame(0)
    inf_pos = f.root_pos.copy()
    inf_pos[1] = np.inf
    with pytest.raises(SchemaError, match="nonfinite"):
        decode(encode(Frame(inf_pos, f.root_quat, f.joint_pos)))
    with pytest.raises(SchemaError, match="quaternion"):
        decode(encode(Frame(f.root_pos, 2 * f.root_quat, f.joint_pos)))


def test_random_bytes_never_crash():
    rng = np.random.default_rng(2)
    valid = encode(_frame())
    kinds = set()
    for i in range(3000):
        if i % 2:
            msg = rng.bytes(int(rng.integers(0, 400)))
        else:  # bit flips of a valid message
            raw = bytearray(valid)
            for _ in range(int(rng.integers(1, 4))):
                raw[int(rng.integers(0, len(raw)))] ^= 1 << int(rng.integers(0, 8))
            msg = bytes(raw)
        try:
            decode(msg)
        except SchemaError as e:
            kinds.add(e.kind)
    assert kinds <= set(ERROR_KINDS) and {"short", "magic", "checksum"} <= kinds
