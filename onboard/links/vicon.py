"""Vicon Tracker "UDP object stream" codec (default port 51001), used by the onboard
reader and by the SITL's emulator (sim_vehicle/vehicle/vicon.py).

Datagram layout, little-endian (public receivers: ``ViconTracker/UDPInterface.hpp`` of the
ROS ``vicon_udp`` package, and Python readers that slice the same offsets)::

    u32 FrameNumber
    u8  ItemsInBlock
    per item:
        u8  ItemID          (0 = object)
        u16 ItemDataSize    (72 for an object: the bytes that follow)
        char ItemName[24]   (NUL padded)
        f64 TransX, TransY, TransZ      mm, Vicon world frame
        f64 RotX, RotY, RotZ            rad, Euler angles, see below

Tracker pads each datagram to a fixed buffer size (readers expect 256, 512 or 1024 bytes);
`encode_frame` pads with zeros to `pad_to` and `decode_frame` ignores bytes after the last
item.

Rotation convention: ``vicon_udp`` builds the object's orientation as
``AngleAxis(RotX, X) * AngleAxis(RotY, Y) * AngleAxis(RotZ, Z)``, i.e. R = Rx·Ry·Rz
(intrinsic X-Y'-Z''), and other readers decode it as scipy's ``from_euler("XYZ", ...)``.
That R maps object-frame vectors to the Vicon world frame. Tandem takes the Vicon world
frame as its world frame (z up) and defines the vehicle's Vicon object with x forward,
y left, z up, so R is Tandem's body→world R_q and this module converts straight to the
scalar-first quaternion of onboard.model.quaternion. Note that R = Rx·Ry·Rz is *not* the
aviation Z-Y-X order of quaternion.from_euler.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import struct

import numpy as np
from onboard.model.quaternion import from_xyz_rotation_scalars, xyz_rotation_from_quaternion


DEFAULT_PORT = 51001
NAME_LENGTH = 24
OBJECT_ITEM_ID = 0
OBJECT_DATA_SIZE = NAME_LENGTH + 6 * 8   # 72
DEFAULT_PAD_TO = 256

_HEAD = struct.Struct("<IB")
_ITEM_HEAD = struct.Struct("<BH")
_OBJECT = struct.Struct(f"<{NAME_LENGTH}s6d")     # name + pose: an object item after its header


class ViconError(ValueError):
    """A malformed Vicon datagram (or an object that cannot be encoded)."""


@dataclasses.dataclass(frozen=True, slots=True)
class ViconObject:
    name: str
    translation_mm: tuple[float, float, float]
    rotation_rad: tuple[float, float, float]     # RotX, RotY, RotZ: R = Rx Ry Rz

    @property
    def position_m(self) -> np.ndarray:
        return np.array(_position_m(self.translation_mm))

    @property
    def quaternion(self) -> np.ndarray:
        return quaternion_from_vicon_rotation(*self.rotation_rad)


@dataclasses.dataclass(frozen=True, slots=True)
class ViconFrame:
    frame_number: int
    objects: tuple[ViconObject, ...]

    def find(self, name: str) -> ViconObject | None:
        for obj in self.objects:
            if obj.name == name:
                return obj
        return None


# Both conversions run once per mocap frame on each side of the stream, with exactly the
# operations of quaternion.multiply / quaternion.rotation_matrix, so the results are the
# same floats, compiled (quaternion.from_xyz_rotation_scalars and
# xyz_rotation_from_quaternion: their trigonometry and products on Python floats, and numpy
# calls on 4-vectors, cost several µs per frame in a flight). The kernels live in the
# quaternion module so that this one, the decoder of what comes off the network, imports no
# numba and stays instrumented for the coverage-guided fuzzer (fuzz/_harness.py leaves numba
# modules alone).

def _position_m(translation_mm) -> tuple[float, float, float]:
    x, y, z = translation_mm               # (the same products as array * 1e-3)
    return (x * 1e-3, y * 1e-3, z * 1e-3)


def quaternion_from_vicon_rotation(rot_x: float, rot_y: float, rot_z: float) -> np.ndarray:
    """Scalar-first body→world quaternion of R = Rx(rot_x) Ry(rot_y) Rz(rot_z)."""
    return np.array(from_xyz_rotation_scalars(rot_x, rot_y, rot_z))


def vicon_rotation_from_quaternion(q) -> tuple[float, float, float]:
    """(RotX, RotY, RotZ) with R_q = Rx Ry Rz: RotY = asin(R02), RotX = atan2(−R12, R22),
    RotZ = atan2(−R01, R00), of q normalised. At RotY = ±90° the split between X and Z is
    arbitrary. ValueError unless q has 4 components."""
    q = np.asarray(q, dtype=float)
    if q.shape != (4,):
        raise ValueError(f"a quaternion has 4 components (got shape {q.shape})")
    return xyz_rotation_from_quaternion(q)


def _pose_values(position_m, quaternion) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(TransX, TransY, TransZ in mm), (RotX, RotY, RotZ) of this pose: an object's two triples."""
    x, y, z = position_m                   # float(v) * 1e3: the products of array * 1e3
    return (float(x) * 1e3, float(y) * 1e3, float(z) * 1e3), vicon_rotation_from_quaternion(quaternion)


def object_from_pose(name: str, position_m, quaternion) -> ViconObject:
    """The object a Vicon Tracker streams for this pose (position in m, unit quaternion)."""
    return ViconObject(name, *_pose_values(position_m, quaternion))


def pose_from_object(obj: ViconObject) -> tuple[np.ndarray, np.ndarray]:
    """(position_m (3,), quaternion (4,) scalar first, body→world)."""
    return obj.position_m, obj.quaternion


@functools.lru_cache(maxsize=64)      # object names repeat every frame
def _encode_name(name: str) -> bytes:
    raw = name.encode("ascii", errors="strict") if name.isascii() else None
    if raw is None or len(raw) >= NAME_LENGTH or b"\0" in raw:
        raise ViconError(f"object name must be ASCII, < {NAME_LENGTH} characters, no NUL: {name!r}")
    return raw.ljust(NAME_LENGTH, b"\0")


@functools.lru_cache(maxsize=64)
def _frame_struct(n_objects: int, pad_to: int | None) -> struct.Struct:
    """The whole datagram as one struct: header, n object items, zero padding."""
    fmt = "<IB" + f"BH{NAME_LENGTH}s6d" * n_objects
    size = struct.calcsize(fmt)
    if pad_to is not None and size < pad_to:
        fmt += f"{pad_to - size}x"
    return struct.Struct(fmt)


def encode_frame(frame: ViconFrame, pad_to: int | None = DEFAULT_PAD_TO) -> bytes:
    """One datagram; zero-padded to `pad_to` bytes when shorter (None: no padding)."""
    return _encode_items(frame.frame_number,
                         [(obj.name, (*obj.translation_mm, *obj.rotation_rad)) for obj in frame.objects],
                         pad_to)


def encode_pose(frame_number: int, name: str, position_m, quaternion,
                pad_to: int | None = DEFAULT_PAD_TO) -> bytes:
    """The datagram of one object at this pose, byte for byte
    encode_frame(ViconFrame(frame_number, (object_from_pose(name, position_m, quaternion),)), pad_to),
    with no object or frame built: the emulator's encoder (sim_vehicle/vehicle/vicon.py), once
    per mocap frame."""
    translation_mm, rotation_rad = _pose_values(position_m, quaternion)
    return _encode_items(frame_number, ((name, (*translation_mm, *rotation_rad)),), pad_to)


def _encode_items(frame_number: int, items, pad_to: int | None) -> bytes:
    """The datagram of (name, (TransX, TransY, TransZ, RotX, RotY, RotZ)) items, after the checks
    of encode_frame."""
    if not 0 <= frame_number <= 0xFFFFFFFF:
        raise ViconError(f"frame number must fit u32 (got {frame_number})")
    if len(items) > 255:
        raise ViconError(f"at most 255 items per block (got {len(items)})")
    fields = [frame_number, len(items)]
    for name, values in items:
        if len(values) != 6 or not all(map(math.isfinite, values)):
            raise ViconError(f"object {name!r} needs 3 finite translations and 3 rotations")
        fields += (OBJECT_ITEM_ID, OBJECT_DATA_SIZE, _encode_name(name), *values)
    return _frame_struct(len(items), pad_to).pack(*fields)


def decode_frame(data: bytes) -> ViconFrame:
    """Parse one datagram; raises ViconError naming what is wrong. Items with another
    ItemID are skipped by their ItemDataSize (forward compatible)."""
    frame_number, items = _decode_items(data)
    return ViconFrame(frame_number, tuple(ViconObject(*item) for item in items))


def decode_pose(data: bytes, name: str) -> tuple[tuple[float, float, float],
                                                 tuple[float, float, float, float]] | None:
    """The pose of object `name` in one datagram — position (m) and scalar-first quaternion,
    the values of pose_from_object(decode_frame(data).find(name)) as tuples of floats — or
    None when the frame has no such object; ViconError as decode_frame raises it. What the
    onboard node takes from each frame: no frame, objects or arrays built."""
    for obj_name, translation_mm, rotation_rad in _decode_items(data)[1]:
        if obj_name == name:
            return _position_m(translation_mm), from_xyz_rotation_scalars(*rotation_rad)
    return None


def _decode_items(data: bytes) -> tuple[int, list[tuple[str, tuple[float, float, float],
                                                          tuple[float, float, float]]]]:
    """(FrameNumber, [(name, translation_mm, rotation_rad) of each object item]): the parse
    and checks of decode_frame."""
    if len(data) < _HEAD.size:
        raise ViconError(f"datagram too short for a header ({len(data)} bytes)")
    frame_number, count = _HEAD.unpack_from(data, 0)
    off = _HEAD.size
    isfinite = math.isfinite
    objects = []
    for i in range(count):
        if off + _ITEM_HEAD.size > len(data):
            raise ViconError(f"item {i} of {count}: header truncated at byte {off}")
        item_id, size = _ITEM_HEAD.unpack_from(data, off)
        off += _ITEM_HEAD.size
        if off + size > len(data):
            raise ViconError(f"item {i} of {count}: data size {size} runs past the datagram "
                             f"({len(data)} bytes)")
        if item_id == OBJECT_ITEM_ID:
            if size < OBJECT_DATA_SIZE:
                raise ViconError(f"item {i}: object data size {size} < {OBJECT_DATA_SIZE}")
            raw_name, x, y, z, rx, ry, rz = _OBJECT.unpack_from(data, off)
            raw_name = raw_name.split(b"\0", 1)[0]
            try:
                name = raw_name.decode("ascii")
            except UnicodeDecodeError:
                raise ViconError(f"item {i}: object name is not ASCII: {raw_name!r}") from None
            if not (isfinite(x) and isfinite(y) and isfinite(z) and isfinite(rx) and isfinite(ry)
                    and isfinite(rz)):
                raise ViconError(f"item {i} ({name!r}): non-finite pose {(x, y, z, rx, ry, rz)}")
            objects.append((name, (x, y, z), (rx, ry, rz)))
        off += size
    return frame_number, objects
