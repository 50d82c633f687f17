"""Wire messages: round trips, schema version and kind, garbage and truncation are DecodeError only."""

import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.messages import (
    ALL_MESSAGES, SCHEMA_VERSION, Camera, Clock, CmdVel, DecodeError, Diag, Odom, State, Stats, Truth,
)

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
        Odom(1, 3, 0.1, 1.0, -2.0, 0.5, 0.3, -0.1),
        CmdVel(1, 4, 0.1, 0.3, 0.2),
        State(0, 5, 0.2, 0.3, 0.1, -3.0),
        Truth(9, 0.3, ((0.0, 1.0, 0.2), (1.0, 2.0, 0.3)), (False, True)),
        Clock(1, 0.033, "running", "lockstep"),
        Diag(2, 1, 0.1, "tracking", 1, (1.5, 1.0), (1.5, NAN, 0.1), True, (0.3, 0.1), (0.4, 0.2),
             (1.0, 6.0, 0.5, 0.4), (False, False, True, False), True, 0.0, 12.0, (1.0, 2.0, 30.0, 40.0), 0.03, 1.2),
        Stats("robot/1", 2.0, {"frames": 10, "skipped": 0, "rate": 29.5}),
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
    good, _ = _split(State(0, 1, 0.2, 0.3, 0.1, 0.0).encode())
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
        State.decode(State(0, 1, 0.2, 0.3, 0.1, 0.0).encode() + b"\x00")
    # A valid message of another kind is not this kind.
    with pytest.raises(DecodeError):
        Odom.decode(CmdVel(1, 1, 0.0, 0.0, 0.0).encode())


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
@given(st.dictionaries(st.text(max_size=8), st.one_of(st.integers(-2**63, 2**64 - 1), st.floats(), st.text(max_size=4), st.none(),
                                                      st.lists(st.integers(-2**31, 2**31), max_size=4)), max_size=10))
def test_random_maps_never_raise_anything_but_decode_error(body):
    body = {"_v": SCHEMA_VERSION, **body}
    for cls in ALL_MESSAGES:
        with pytest.raises(DecodeError):
            cls.decode(_frame({**body, "_k": cls.KIND}))


def test_camera_wire_built_by_from_arrays_matches_the_generic_encoding():
    from common.messages import Camera, Message

    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
    depth = rng.uniform(0.6, 8.0, (12, 16)).astype(np.float32)
    depth[0, :4] = np.nan
    msg = Camera.from_arrays(2, 7, 1.25, rgb, depth)
    generic = Message.encode(msg)  # the base class's encoder, field by field
    a, b = Camera.decode(bytes(msg.encode())), Camera.decode(generic)
    assert (a.robot, a.seq, a.stamp, a.width, a.height) == (b.robot, b.seq, b.stamp, b.width, b.height) == (2, 7, 1.25, 16, 12)
    np.testing.assert_array_equal(a.rgb_array(), rgb)
    np.testing.assert_array_equal(a.depth_array(), b.depth_array())
    assert np.isnan(a.depth_array()[0, :4]).all()
    np.testing.assert_allclose(a.depth_array()[1:], depth[1:], atol=0.0006)


_TRICKY = [8, 6, 8.0, 6.0, 2, 7, 1.5, 0, -8, 2**63, True, False, None, "camera", "odom", b"camera", SCHEMA_VERSION,
           float(SCHEMA_VERSION), [144, 96], [143, 96], [144.0, 96.0], [144.0, 96], [144, 96.0], [True, 96],
           [144, 96, 0], [96, 144], bytes([144, 96]), math.inf, math.nan, 1.5e300]


def _camera_fields(msg: Camera) -> tuple:
    return msg.robot, msg.seq, msg.stamp, msg.width, msg.height, bytes(msg.rgb), bytes(msg.depth_mm)


def _check_short_path_agrees(body: dict, blobs: bytes) -> bool:
    """Camera.decode and its short path agree with the generic decode on this payload; True if the short path took it."""
    from common.messages import Message

    data = _frame(body, blobs)
    try:
        generic = _camera_fields(Message.decode.__func__(Camera, data))
    except DecodeError:
        generic = None
    short = Camera._decode_well_formed(data)
    if short is not None:
        assert _camera_fields(short) == generic, body
    try:
        assert _camera_fields(Camera.decode(data)) == generic, body
    except DecodeError:
        assert generic is None, body
    return short is not None


def test_camera_short_path_accepts_only_what_the_generic_decode_accepts():
    body, blobs = _split(_examples()[0].encode())
    assert _check_short_path_agrees(body, blobs)  # a well-formed frame takes the short path
    for key in [*body, "x"]:
        for value in _TRICKY:
            _check_short_path_agrees({**body, key: value}, blobs)
        _check_short_path_agrees({k: v for k, v in body.items() if k != key}, blobs)
    for cut in (-3, -1, 1, 3):
        _check_short_path_agrees(body, blobs[:cut] if cut < 0 else blobs + b"\x00" * cut)
    _check_short_path_agrees({**body, "width": 6, "height": 8}, blobs)  # same pixels, other shape: valid
    _check_short_path_agrees({**body, "stamp": 2}, blobs)  # an int stamp is valid (generic path)
    for empty in ("width", "height"):  # no pixels, no bytes
        _check_short_path_agrees({**body, empty: 0, "_b": [0, 0]}, b"")
    w, h = 1921, 1080  # one pixel row more than the largest frame, with the bytes to match
    _check_short_path_agrees({**body, "width": w, "height": h, "_b": [3 * w * h, 2 * w * h]}, bytes(5 * w * h))


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(["_v", "_k", "_b", "robot", "seq", "stamp", "width", "height", "x"]),
                       st.one_of(st.sampled_from(_TRICKY), st.integers(-2**63, 2**64 - 1), st.floats()), max_size=3))
def test_camera_short_path_agrees_on_combined_changes(changes):
    body, blobs = _split(_examples()[0].encode())
    _check_short_path_agrees({**body, **changes}, blobs)


def test_camera_short_path_takes_well_formed_frames():
    for shape in ((6, 8), (120, 160), (1, 1)):
        msg = Camera.from_arrays(3, 11, 2.5, np.zeros((*shape, 3), np.uint8), np.full(shape, 2.0, np.float32))
        assert _check_short_path_agrees(*_split(bytes(msg.encode())))
