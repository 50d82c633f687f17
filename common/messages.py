"""Wire messages of the distributed runtime: msgpack maps with a schema version, validated on decode.

Every payload is a 4-byte little-endian length, a msgpack map {"_v": SCHEMA_VERSION, "_k":
<kind>, <field>: <value>, ...} of that length, then the message's large byte fields (Camera
images) back to back, their sizes listed in the map under "_b" so that they are decoded as
zero-copy views instead of being copied out of msgpack (a Camera payload writes every number
of its map at full width, so a well-formed frame is read at fixed offsets: Camera.decode). A
payload of another version, another kind, with a missing, extra or ill-typed field, a
non-finite number where a finite one is needed, or an image whose byte count does not match
its shape fails `decode` with DecodeError (the bus drops and counts it; nothing raises into a
node). Units: metres, radians, seconds, m/s, rad/s; poses and headings in the world frame
(REP 103), commands in the body frame. Stamps are the run clock: simulation time [s].

Camera depth travels as little-endian uint16 millimetres, 0 = no return (1 mm resolution,
up to 65.535 m; the camera's 0.6-8 m range fits), and is decoded to float32 metres with NaN
for no return, the World's convention.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass
from typing import Annotated, Any, Callable, ClassVar, TypeVar

import msgpack
import numpy as np

from fovguard.common.checks import DecodeError, checks_of, count, counters, flags, nan_ok, num, one_of, poses, text, vec
from fovguard.common.geometry import Pose
from fovguard.common.step import StepRecord

__all__ = ["ALL_MESSAGES", "Camera", "Clock", "CmdVel", "DecodeError", "Diag", "Message", "Odom", "State", "Stats",
           "Truth", "new_incarnation", "wire"]

SCHEMA_VERSION = 3  # 2: State and Clock carry their sender's incarnation; 3: the step's filter status
MAX_PIXELS = 1920 * 1080
_HEAD = struct.Struct("<I")  # byte length of the msgpack header that follows


M = TypeVar("M", bound="Message")


def wire(cls: type[M] | None = None, *, repr: bool = True):
    """Make a message class: a frozen dataclass constructed by keyword, whose SCHEMA (field -> check) is read
    from its fields' annotations (`robot: Annotated[int, count]`); BLOBS fields travel after the header."""

    def make(c: type[M]) -> type[M]:
        c = dataclass(frozen=True, kw_only=True, repr=repr)(c)
        c.SCHEMA = checks_of(c, skip=c.BLOBS)
        c._WIRE_KEYS = frozenset(c.SCHEMA) | {"_v", "_k"} | ({"_b"} if c.BLOBS else set())
        return c

    return make if cls is None else make(cls)


class Message:
    """Base of every wire message (made with @wire): KIND names it on the wire, SCHEMA validates each field."""

    KIND: ClassVar[str]
    SCHEMA: ClassVar[dict[str, Callable[[Any], Any]]]  # the msgpack header's fields and their checks, from @wire
    BLOBS: ClassVar[tuple[str, ...]] = ()  # large byte fields carried after the msgpack header
    MAX_BYTES: ClassVar[int] = 65536  # the largest valid payload: a longer one is refused before decoding
    _WIRE_KEYS: ClassVar[frozenset[str]] = frozenset()  # the header's keys: SCHEMA's, _v, _k (and _b)

    def validate(self) -> None:
        """Extra checks across fields (sizes); raise DecodeError."""

    def encode(self) -> bytes:
        body: dict = {"_v": SCHEMA_VERSION, "_k": self.KIND}
        body.update((k, self.__dict__[k]) for k in self.SCHEMA)  # in SCHEMA's order; tuples pack as arrays
        if not self.BLOBS:
            head = msgpack.packb(body, use_bin_type=True)
            return _HEAD.pack(len(head)) + head
        blobs = [self.__dict__[name] for name in self.BLOBS]
        body["_b"] = [len(b) for b in blobs]
        head = msgpack.packb(body, use_bin_type=True)
        return b"".join([_HEAD.pack(len(head)), head, *blobs])

    @classmethod
    def decode(cls: type[M], data: bytes) -> M:
        """The message in `data`; DecodeError (never anything else) when it is not one.

        Blob fields are zero-copy read-only memoryviews into `data`. The header's keys are
        checked in one comparison; the reason for a mismatch is worked out only then."""
        n = len(data)
        if n < _HEAD.size:
            raise DecodeError("shorter than the frame header")
        (n_head,) = _HEAD.unpack_from(data)
        end = _HEAD.size + n_head
        if end > n:
            raise DecodeError("truncated header")
        try:
            body = msgpack.unpackb(data[_HEAD.size:end], raw=False, strict_map_key=True)
        except Exception as err:  # msgpack raises several types for garbage and truncation
            raise DecodeError(f"not msgpack ({type(err).__name__})") from None
        if (type(body) is not dict or body.keys() != cls._WIRE_KEYS
                or body["_v"] != SCHEMA_VERSION or body["_k"] != cls.KIND):
            raise DecodeError(cls._header_error(body))
        values = {}
        for name, check in cls.SCHEMA.items():
            try:
                values[name] = check(body[name])
            except DecodeError as err:
                raise DecodeError(f"{cls.KIND}.{name}: {err}") from None
        if cls.BLOBS:
            sizes = body["_b"]
            if not (type(sizes) is list and len(sizes) == len(cls.BLOBS)
                    and all(type(k) is int and k >= 0 for k in sizes)):
                raise DecodeError(f"{cls.KIND}: blob table does not match its {len(cls.BLOBS)} blob field(s)")
            if end + sum(sizes) != n:
                raise DecodeError(f"{cls.KIND}: {n} bytes, the header announces {end + sum(sizes)}")
            view = memoryview(data)
            for name, k in zip(cls.BLOBS, sizes):
                values[name] = view[end:end + k].toreadonly()
                end += k
        elif end != n:
            raise DecodeError(f"{cls.KIND}: {n} bytes, the header announces {end}")
        msg = object.__new__(cls)  # every field validated above; skip the frozen __init__
        msg.__dict__.update(values)
        msg.validate()
        return msg

    @classmethod
    def _header_error(cls, body: Any) -> str:
        """Why a decoded msgpack header is not this class's (the first reason found)."""
        if not isinstance(body, dict):
            return "not a map"
        if body.get("_v") != SCHEMA_VERSION:
            return f"schema version {body.get('_v')!r:.20}, expected {SCHEMA_VERSION}"
        if body.get("_k") != cls.KIND:
            return f"kind {body.get('_k')!r:.20}, expected {cls.KIND!r}"
        if cls.BLOBS and "_b" not in body:
            return f"{cls.KIND}: blob table does not match its {len(cls.BLOBS)} blob field(s)"
        keys, names = {str(k) for k in body} - {"_v", "_k", "_b"}, set(cls.SCHEMA)
        return f"{cls.KIND}: missing {sorted(names - keys)} extra {sorted(keys - names)}"


@dataclass(frozen=True, kw_only=True)
class RobotMessage(Message):
    """The fields every message about one robot starts with: which robot, its sequence number, its stamp."""

    robot: Annotated[int, count]
    seq: Annotated[int, count]
    stamp: Annotated[float, num]  # run clock [s]


def _camera_header_layout(kind: str) -> tuple[struct.Struct, tuple[bytes, ...]]:
    """The start of a Camera payload: the 4-byte length and the msgpack map {"_v", "_k", "robot",
    "seq", "stamp", "width", "height", "_b": [rgb bytes, depth bytes]}, every number at full width
    (uint64, float64), so each value sits at a fixed offset. Returns the Struct (big-endian, as
    msgpack) whose even items are the constant bytes between the values, and those bytes."""
    u64, f64, key = b"\xcf", b"\xcb", msgpack.packb
    consts = [
        b"\x88" + key("_v") + key(SCHEMA_VERSION) + key("_k") + key(kind) + key("robot") + u64,  # map of 8
        key("seq") + u64, key("stamp") + f64, key("width") + u64, key("height") + u64,
        key("_b") + b"\x92" + u64, u64,  # array of 2
    ]
    consts[0] = _HEAD.pack(sum(map(len, consts)) + 7 * 8) + consts[0]  # the length prefix is constant too
    return struct.Struct(">" + "".join(f"{len(c)}s{v}" for c, v in zip(consts, "QQdQQQQ"))), tuple(consts)


@wire(repr=False)
class Camera(RobotMessage):
    """One RGB-D frame of robot `robot`'s body-fixed camera, stamped with simulation time [s]."""

    KIND: ClassVar[str] = "camera"
    BLOBS: ClassVar[tuple[str, ...]] = ("rgb", "depth_mm")
    width: Annotated[int, count]
    height: Annotated[int, count]
    rgb: bytes | memoryview  # H*W*3 uint8, row-major, row 0 at the top
    depth_mm: bytes | memoryview  # H*W little-endian uint16 millimetres, 0 = no return

    def __repr__(self) -> str:
        return f"Camera(robot={self.robot}, seq={self.seq}, stamp={self.stamp}, {self.width}x{self.height})"

    @classmethod
    def decode(cls, data: bytes) -> "Camera":
        """Message.decode, through a short path when the payload is a well-formed frame.

        Frames are the bulk of the traffic, and they arrive on a thread woken from idle, where
        every Python call runs from cold caches: there the generic field-by-field checks are a
        large share of a frame's trip (docs/results.md). `from_arrays` writes the header's numbers at full
        width (the same msgpack map), so one struct unpack at fixed offsets reads such a frame.
        Anything else (another encoder's header, any defect) takes the generic path and its error."""
        msg = cls._decode_well_formed(data)
        return msg if msg is not None else super().decode(data)

    @classmethod
    def _decode_well_formed(cls, data: bytes) -> "Camera | None":
        """The frame in `data` if its header is the fixed-width one of `from_arrays` and every
        value in it is valid, else None (never raises)."""
        try:
            t = _CAMERA_HEAD.unpack_from(data)
        except struct.error:  # shorter than that header
            return None
        robot, seq, stamp, w, h, n_rgb, n_depth = t[1::2]
        px = w * h  # unsigned: > 0 when both are
        if not (t[::2] == _CAMERA_CONSTS and robot < 2**63 and seq < 2**63 and 0 < px <= MAX_PIXELS
                and stamp - stamp == 0.0  # finite
                and n_rgb == 3 * px and n_depth == 2 * px and len(data) == _CAMERA_END + 5 * px):
            return None
        view = memoryview(data).toreadonly()
        msg = object.__new__(cls)
        msg.__dict__.update(robot=robot, seq=seq, stamp=stamp, width=w, height=h,
                            rgb=view[_CAMERA_END:_CAMERA_END + 3 * px], depth_mm=view[_CAMERA_END + 3 * px:])
        return msg

    def validate(self) -> None:
        n = self.width * self.height
        if not 0 < n <= MAX_PIXELS:
            raise DecodeError(f"camera: bad image size {self.width}x{self.height}")
        if len(self.rgb) != 3 * n or len(self.depth_mm) != 2 * n:
            raise DecodeError(f"camera: {len(self.rgb)} rgb / {len(self.depth_mm)} depth bytes "
                              f"for {self.width}x{self.height}")

    @classmethod
    def from_arrays(cls, robot: int, seq: int, stamp: float, rgb: np.ndarray, depth_m: np.ndarray) -> "Camera":
        """Pack an HxWx3 uint8 frame and an HxW depth image [m] (NaN = no return).

        The wire payload is built here, once: the images are written straight into it (one
        copy each, the depth converted to millimetres in place), and `encode` returns it."""
        h, w = depth_m.shape
        if rgb.shape != (h, w, 3) or rgb.dtype != np.uint8:
            raise ValueError(f"rgb {rgb.shape} {rgb.dtype} does not match depth {depth_m.shape}")
        n = h * w
        off = _CAMERA_END
        wire = bytearray(off + 5 * n)
        wire[:off] = _camera_head(robot, seq, stamp, w, h)
        np.frombuffer(wire, np.uint8, 3 * n, off).reshape(h, w, 3)[...] = rgb
        mm = np.frombuffer(wire, "<u2", n, off + 3 * n).reshape(h, w)
        metres = np.nan_to_num(np.asarray(depth_m, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
        mm[...] = np.clip(np.rint(metres * 1000.0), 0, 65535)
        view = memoryview(wire)
        msg = cls(robot=robot, seq=seq, stamp=float(stamp), width=w, height=h, rgb=view[off:off + 3 * n].toreadonly(),
                  depth_mm=view[off + 3 * n:].toreadonly())
        object.__setattr__(msg, "_wire", wire)
        return msg

    def encode(self) -> bytes | bytearray:
        """The payload from_arrays built, or the same layout from the fields."""
        wire = self.__dict__.get("_wire")
        if wire is not None:
            return wire
        head = _camera_head(self.robot, self.seq, self.stamp, self.width, self.height)
        return b"".join([head, self.rgb, self.depth_mm])

    def rgb_array(self) -> np.ndarray:
        """(H, W, 3) uint8, read-only view of the payload."""
        return np.frombuffer(self.rgb, np.uint8).reshape(self.height, self.width, 3)

    def depth_array(self) -> np.ndarray:
        """(H, W) float32 depth [m], NaN where there was no return."""
        mm = np.frombuffer(self.depth_mm, "<u2").reshape(self.height, self.width)
        depth = mm.astype(np.float32) / 1000.0
        depth[mm == 0] = np.nan
        return depth


_CAMERA_HEAD, _CAMERA_CONSTS = _camera_header_layout(Camera.KIND)
_CAMERA_END = _CAMERA_HEAD.size  # where a Camera payload's images start
Camera.MAX_BYTES = 2 * _CAMERA_END + 5 * MAX_PIXELS  # the largest frame, with room for another encoder's header


def _camera_head(robot: int, seq: int, stamp: float, width: int, height: int) -> bytes:
    """Length prefix and fixed-width header of a Camera payload (ValueError for what it cannot hold)."""
    if not (0 <= robot < 2**63 and 0 <= seq < 2**63 and 0 <= width < 2**63 and 0 <= height < 2**63):
        raise ValueError(f"robot {robot}, seq {seq}, {width}x{height}: expected non-negative 63-bit integers")
    n = width * height
    values = (robot, seq, float(stamp), width, height, 3 * n, 2 * n)
    return _CAMERA_HEAD.pack(*(x for pair in zip(_CAMERA_CONSTS, values) for x in pair))


@wire
class Odom(RobotMessage):
    """Robot's own odometry and IMU heading: world-frame pose [m, m, rad], body-frame velocity [m/s, rad/s]."""

    KIND: ClassVar[str] = "odom"
    x: Annotated[float, num]
    y: Annotated[float, num]
    theta: Annotated[float, num]
    v: Annotated[float, num]
    omega: Annotated[float, num]

    @property
    def pose(self) -> Pose:
        return Pose(self.x, self.y, self.theta)


@wire
class CmdVel(RobotMessage):
    """Body-frame command [m/s, rad/s]; stamp = the stamp of the frame/odometry it answers."""

    KIND: ClassVar[str] = "cmd_vel"
    v: Annotated[float, num]
    omega: Annotated[float, num]


def new_incarnation() -> int:
    """A process's incarnation: its start time [ns since the epoch]. A restarted process has a
    larger one, so its receivers tell its messages from the leftovers of the one before."""
    return time.time_ns()


@wire
class State(RobotMessage):
    """What a robot tells its follower: its command [m/s, rad/s], IMU heading (world frame) [rad] and when they
    were valid (run clock) [s]. seq counts up within one incarnation `inc` of the sending process (new_incarnation)."""

    KIND: ClassVar[str] = "state"
    v: Annotated[float, num]
    omega: Annotated[float, num]
    theta: Annotated[float, num]
    inc: Annotated[int, count]


@wire
class Truth(Message):
    """Ground truth of one simulator tick, for logging, metrics and the explicit oracle only.

    poses[i] = (x, y, theta) of robot i (world frame); visible[i] = robot i-1 showed enough
    pixels in robot i's latest rendered frame (visible[0] is False: robot 0 has no leader).
    """

    KIND: ClassVar[str] = "truth"
    seq: Annotated[int, count]
    stamp: Annotated[float, num]
    poses: Annotated[tuple, poses]
    visible: Annotated[tuple, flags]

    def validate(self) -> None:
        if len(self.visible) != len(self.poses):
            raise DecodeError("truth: visible and poses differ in length")


@wire
class Clock(Message):
    """The simulator's clock: waiting for robots, running, or done (robots then exit).

    inc is the simulator's incarnation (new_incarnation): robots keep to the one they first heard.
    end is the stamp of the run's last tick [s]: a 'done' at it is the run's planned end."""

    KIND: ClassVar[str] = "clock"
    seq: Annotated[int, count]
    stamp: Annotated[float, num]
    state: Annotated[str, one_of("waiting", "running", "done")]
    clock: Annotated[str, one_of("realtime", "lockstep")]
    inc: Annotated[int, count]
    end: Annotated[float, num]


@wire
class Diag(RobotMessage, StepRecord):
    """A follower's step record (common.step.StepRecord: estimates, set points, filter) with its
    robot, sequence number and stamp, the command it applied and its timings, for metrics and logs."""

    KIND: ClassVar[str] = "diag"
    u: Annotated[tuple, vec(2, num)]  # the applied command [v, omega]
    box: Annotated[tuple, vec(4, nan_ok)]  # tracker box (x0, y0, x1, y1) [px], NaN when none
    leader_age_s: Annotated[float, nan_ok]
    compute_ms: Annotated[float, nan_ok]  # frame received -> command published


@wire
class Stats(Message):
    """A process's counters (frames, skipped, rejected payloads, link counters), published ~2 Hz."""

    KIND: ClassVar[str] = "stats"
    source: Annotated[str, text]  # "sim", "robot/<i>"
    stamp: Annotated[float, nan_ok]
    counters: Annotated[dict, counters]


ALL_MESSAGES: tuple[type[Message], ...] = (Camera, Odom, CmdVel, State, Truth, Clock, Diag, Stats)
