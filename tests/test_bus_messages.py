"""Wire messages: round trips, schema version and kind, garbage and truncation are DecodeError only."""

import dataclasses
import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fovguard.common.messages import (
    ALL_MESSAGES,
    SCHEMA_VERSION,
    Camera,
    Clock,
    CmdVel,
    DecodeError,
    Diag,
    Message,
    Odom,
    State,
    Stats,
    Truth,
    wire,
)
from fovguard.common.step import STEP_FIELDS

NAN = math.nan


def _split(data: bytes) -> tuple[dict, bytes]:
    """(msgpack header map, blob bytes) of an encoded message."""
    n = int.from_bytes(data[:4], "little")
    return msgpack.unpackb(data[4:4 + n]), data[4 + n:]


def _frame(body: dict, blobs: bytes = b"") -> bytes:
    head = msgpack.packb(body)
    return len(head).to_bytes(4, "little") + head + blobs


def _examples():
    rgb = np.arange(6 * 8 * 3, dtype=np.uint8).reshape(6, 8, 3)
    depth = np.linspace(0.5, 9.0, 48, dtype=np.float32).reshape(6, 8)
    depth[0, 0] = np.nan
    return [
        Camera.from_arrays(2, 7, 1.5, rgb, depth),
        Odom(robot=1, seq=3, stamp=0.1, x=1.0, y=-2.0, theta=0.5, v=0.3, omega=-0.1),
        CmdVel(robot=1, seq=4, stamp=0.1, v=0.3, omega=0.2),
        State(robot=0, seq=5, stamp=0.2, v=0.3, omega=0.1, theta=-3.0, inc=7),
        Truth(seq=9, stamp=0.3, poses=((0.0, 1.0, 0.2), (1.0, 2.0, 0.3)), visible=(False, True)),
        Clock(seq=1, stamp=0.033, state="running", clock="lockstep", inc=9, end=70.0),
        Diag(robot=2, seq=1, stamp=0.1, mode="tracking", stage=1, setpoint=(1.5, 1.0), est=(1.5, NAN, 0.1),
             in_view=True, u=(0.3, 0.1), u_nominal=(0.4, 0.2), h=(1.0, 6.0, 0.5, 0.4),
             active=(False, False, True, False), modified=True, filter="solved", slack=0.0, solve_us=12.0,
             box=(1.0, 2.0, 30.0, 40.0), leader_age_s=0.03, compute_ms=1.2),
        Stats(source="robot/1", stamp=2.0, counters={"frames": 10, "skipped": 0, "rate": 29.5}),
    ]


@pytest.mark.parametrize("msg", _examples(), ids=lambda m: m.KIND)
def test_round_trip(msg):
    back = type(msg).decode(msg.encode())
    assert back.encode() == msg.encode()


def test_camera_depth_is_uint16_millimetres_with_nan_for_no_return():
    cam = _examples()[0]
    assert len(cam.depth_mm) == 2 * 6 * 8
    d = Camera.decode(cam.encode()).depth_array()
    assert d.dtype == np.float32 and np.isnan(d[0, 0])
    src = np.linspace(0.5, 9.0, 48, dtype=np.float32).reshape(6, 8)
    assert np.nanmax(np.abs(d - src)) <= 0.0005 + 1e-6
    assert np.array_equal(Camera.decode(cam.encode()).rgb_array(), np.arange(144, dtype=np.uint8).reshape(6, 8, 3))


@pytest.mark.parametrize("msg", _examples(), ids=lambda m: m.KIND)
def test_every_strict_prefix_is_rejected(msg):
    data = msg.encode()
    for n in sorted({0, 1, 2, len(data) // 3, len(data) // 2, len(data) - 2, len(data) - 1}):
        with pytest.raises(DecodeError):
            type(msg).decode(data[:n])


def test_wrong_version_kind_extra_missing_and_bad_types_are_rejected():
    good, _ = _split(State(robot=0, seq=1, stamp=0.2, v=0.3, omega=0.1, theta=0.0, inc=1).encode())
    for mutate in (
        lambda b: b.update(_v=SCHEMA_VERSION + 1),
        lambda b: b.update(_k="odom"),
        lambda b: b.update(extra=1),
        lambda b: b.pop("theta"),
        lambda b: b.update(v="fast"),
        lambda b: b.update(v=True),
        lambda b: b.update(seq=-1),
        lambda b: b.update(theta=float("inf")),
        lambda b: b.update(omega=float("nan")),
    ):
        body = dict(good)
        mutate(body)
        with pytest.raises(DecodeError):
            State.decode(_frame(body))
    with pytest.raises(DecodeError):  # the frame length must match exactly
        State.decode(State(robot=0, seq=1, stamp=0.2, v=0.3, omega=0.1, theta=0.0, inc=1).encode() + b"\x00")
    # A valid message of another kind is not this kind.
    with pytest.raises(DecodeError):
        Odom.decode(CmdVel(robot=1, seq=1, stamp=0.0, v=0.0, omega=0.0).encode())


def test_camera_with_bytes_not_matching_its_shape_is_rejected():
    body, blobs = _split(_examples()[0].encode())
    assert Camera.decode(_frame(body, blobs)).width == 8
    body["width"] = 9
    with pytest.raises(DecodeError):
        Camera.decode(_frame(body, blobs))
    body["width"], body["height"] = 0, 0
    with pytest.raises(DecodeError):
        Camera.decode(_frame(body, blobs))
    body["width"], body["height"], body["_b"] = 8, 6, [144, 95]  # blob table not matching the bytes
    with pytest.raises(DecodeError):
        Camera.decode(_frame(body, blobs))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512))
def test_random_bytes_never_raise_anything_but_decode_error(data):
    for cls in ALL_MESSAGES:
        try:
            cls.decode(data)
        except DecodeError:
            pass


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.text(max_size=8),
                      st.one_of(st.integers(-2**63, 2**64 - 1), st.floats(), st.text(max_size=4), st.none(),
                                st.lists(st.integers(-2**31, 2**31), max_size=4)), max_size=10))
def test_random_maps_never_raise_anything_but_decode_error(body):
    body = {"_v": SCHEMA_VERSION, **body}
    for cls in ALL_MESSAGES:
        with pytest.raises(DecodeError):
            cls.decode(_frame({**body, "_k": cls.KIND}))


def test_camera_wire_built_by_from_arrays_matches_the_generic_encoding():
    from fovguard.common.messages import Camera, Message

    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
    depth = rng.uniform(0.6, 8.0, (12, 16)).astype(np.float32)
    depth[0, :4] = np.nan
    msg = Camera.from_arrays(2, 7, 1.25, rgb, depth)
    generic = Message.encode(msg)  # the base class's encoder, field by field
    a, b = Camera.decode(bytes(msg.encode())), Camera.decode(generic)
    assert ((a.robot, a.seq, a.stamp, a.width, a.height) == (b.robot, b.seq, b.stamp, b.width, b.height)
            == (2, 7, 1.25, 16, 12))
    np.testing.assert_array_equal(a.rgb_array(), rgb)
    np.testing.assert_array_equal(a.depth_array(), b.depth_array())
    assert np.isnan(a.depth_array()[0, :4]).all()
    np.testing.assert_allclose(a.depth_array()[1:], depth[1:], atol=0.0006)


_TRICKY = [8, 6, 8.0, 6.0, 2, 7, 1.5, 0, -8, 2**63, True, False, None, "camera", "odom", b"camera", SCHEMA_VERSION,
           float(SCHEMA_VERSION), [144, 96], [143, 96], [144.0, 96.0], [144.0, 96], [144, 96.0], [True, 96],
           [144, 96, 0], [96, 144], bytes([144, 96]), math.inf, math.nan, 1.5e300]


def _camera_fields(msg: Camera) -> tuple:
    return msg.robot, msg.seq, msg.stamp, msg.width, msg.height, bytes(msg.rgb), bytes(msg.depth_mm)


def _check_short_path_agrees(data: bytes) -> bool:
    """Camera.decode and its short path agree with the generic decode on this payload; True if the
    short path took it."""
    from fovguard.common.messages import Message

    try:
        generic = _camera_fields(Message.decode.__func__(Camera, data))
    except DecodeError:
        generic = None
    short = Camera._decode_well_formed(data)
    if short is not None:
        assert _camera_fields(short) == generic, data[:120]
    try:
        assert _camera_fields(Camera.decode(data)) == generic, data[:120]
    except DecodeError:
        assert generic is None, data[:120]
    return short is not None


def _fixed(values: tuple, consts: tuple | None = None, blobs: bytes | None = None,
           head_len: int | None = None) -> bytes:
    """A payload with from_arrays' fixed-width header holding values (robot, seq, stamp, width,
    height, rgb bytes, depth bytes); blobs default to the byte counts in values."""
    from fovguard.common.messages import _CAMERA_CONSTS, _CAMERA_HEAD

    head = _CAMERA_HEAD.pack(*(x for pair in zip(consts or _CAMERA_CONSTS, values) for x in pair))
    if head_len is not None:  # the length prefix
        head = head_len.to_bytes(4, "little") + head[4:]
    return head + (bytes(values[5] + values[6]) if blobs is None else blobs)


_BASE = (2, 7, 1.5, 8, 6, 144, 96)  # _examples()[0]
_INTS = [0, 1, 2, 5, 6, 8, 96, 143, 144, 145, 2**32, 2**63 - 1, 2**63, 2**64 - 1]
_FLOATS = [0.0, -0.0, 1.5, -1.5, 5e-324, 1.5e300, math.inf, -math.inf, math.nan]


def test_camera_frames_from_arrays_take_the_short_path():
    assert bytes(_examples()[0].encode()) == _fixed(_BASE, blobs=_split(_examples()[0].encode())[1])
    for shape in ((6, 8), (120, 160), (1, 1)):
        msg = Camera.from_arrays(3, 11, 2.5, np.zeros((*shape, 3), np.uint8), np.full(shape, 2.0, np.float32))
        assert _check_short_path_agrees(bytes(msg.encode()))
    with pytest.raises(ValueError, match="non-negative 63-bit"):
        Camera.from_arrays(-1, 0, 0.0, np.zeros((1, 1, 3), np.uint8), np.zeros((1, 1), np.float32))


def test_camera_short_path_accepts_only_what_the_generic_decode_accepts():
    from fovguard.common.messages import _CAMERA_CONSTS

    blobs = _split(_examples()[0].encode())[1]
    assert _check_short_path_agrees(_fixed(_BASE, blobs=blobs))
    for slot in range(7):  # every value, with the blobs of the example (so a size change is a mismatch)
        for value in _FLOATS if slot == 2 else _INTS:
            _check_short_path_agrees(_fixed(_BASE[:slot] + (value,) + _BASE[slot + 1:], blobs=blobs))
    for i, const in enumerate(_CAMERA_CONSTS):  # every constant byte changed
        for j in range(len(const)):
            for flip in (1, 0x80):
                changed = const[:j] + bytes([const[j] ^ flip]) + const[j + 1:]
                consts = _CAMERA_CONSTS[:i] + (changed,) + _CAMERA_CONSTS[i + 1:]
                assert not _check_short_path_agrees(_fixed(_BASE, consts, blobs))
    for n in (110, 112, 0, 2**32 - 1):  # a header length that is not the header's (111)
        assert not _check_short_path_agrees(_fixed(_BASE, blobs=blobs, head_len=n))
    for cut in (-3, -1, 1, 3):
        assert not _check_short_path_agrees(_fixed(_BASE, blobs=blobs[:cut] if cut < 0 else blobs + bytes(cut)))
    assert _check_short_path_agrees(_fixed((2, 7, 1.5, 6, 8, 144, 96), blobs=blobs))  # same pixels, other shape
    for empty in ((2, 7, 1.5, 0, 6, 0, 0), (2, 7, 1.5, 8, 0, 0, 0)):  # no pixels, no bytes
        assert not _check_short_path_agrees(_fixed(empty))
    w, h = 1921, 1080  # one pixel row more than the largest frame, with the bytes to match
    assert not _check_short_path_agrees(_fixed((2, 7, 1.5, w, h, 3 * w * h, 2 * w * h)))
    for cut in (0, 4, 50, 114, 115):  # shorter than the fixed header, or no images
        _check_short_path_agrees(_fixed(_BASE, blobs=blobs)[:cut])


@settings(max_examples=300, deadline=None)
@given(st.tuples(*[st.integers(0, 2**64 - 1)] * 2, st.floats(), *[st.integers(0, 2**64 - 1)] * 4).filter(
    lambda v: v[5] + v[6] < 10**6))
def test_camera_short_path_agrees_on_any_header_values(values):
    _check_short_path_agrees(_fixed(values))


def test_camera_frames_of_another_encoder_take_the_generic_path():
    """The generic encoding of the same fields, and its single-key changes: decode as before."""
    body, blobs = _split(_examples()[0].encode())
    assert not _check_short_path_agrees(_frame(body, blobs))
    assert Camera.decode(_frame(body, blobs)).width == 8
    for key in [*body, "x"]:
        for value in _TRICKY:
            _check_short_path_agrees(_frame({**body, key: value}, blobs))
        _check_short_path_agrees(_frame({k: v for k, v in body.items() if k != key}, blobs))


def test_diag_is_the_step_record_with_its_robot_stamp_and_timings():
    assert set(Diag.SCHEMA) == {f.name for f in dataclasses.fields(Diag)} >= set(STEP_FIELDS)


@pytest.mark.parametrize("cls", ALL_MESSAGES, ids=lambda c: c.KIND)
def test_each_schema_is_its_fields_and_construction_is_by_keyword(cls):
    """One source: the fields' annotations name their checks; no message is built from positions."""
    assert tuple(cls.SCHEMA) == tuple(f.name for f in dataclasses.fields(cls) if f.name not in cls.BLOBS)
    with pytest.raises(TypeError):
        cls(*range(len(dataclasses.fields(cls))))


def test_a_wire_field_without_a_check_is_refused_when_the_class_is_made():
    with pytest.raises(TypeError, match="Annotated"):
        @wire
        class Bad(Message):
            KIND = "bad"
            robot: int


@pytest.mark.parametrize("field, value", [("mode", "dancing"), ("filter", "solved inaccurate"), ("mode", 3)])
def test_a_step_outside_its_types_is_rejected(field, value):
    body, _ = _split(_examples()[6].encode())
    body[field] = value
    with pytest.raises(DecodeError, match=f"diag.{field}: expected"):
        Diag.decode(_frame(body))
