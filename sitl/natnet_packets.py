"""NatNet 3.x wire format (OptiTrack Motive's streaming protocol): encoders and decoders.

Every packet is little-endian: `uint16 message id, uint16 payload bytes, payload`. The layouts
follow the NatNet SDK's direct-depacketization sample (PacketClient) for NatNet 3.0/3.1
(4.0 is byte-identical for what is sent here: rigid bodies with no per-body markers):

  NAT_SERVERINFO payload: char name[256], uint8 app_version[4], uint8 natnet_version[4],
      uint64 high-res clock frequency (ticks/s), uint16 data port, uint8 is_multicast,
      uint8 multicast group[4]                                  (279 bytes)
  NAT_MODELDEF payload: int32 n_datasets, then per dataset int32 type (1 = rigid body):
      name\\0, int32 id, int32 parent id, float32 offset x, y, z,
      int32 n_markers, n_markers·3 float32 positions, n_markers int32 active labels
  NAT_FRAMEOFDATA payload: int32 frame number, int32 n_marker_sets (+ sets),
      int32 n_other_markers (+ 3 float32 each), int32 n_rigid_bodies, per body
      int32 id, float32 x, y, z, qx, qy, qz, qw, float32 mean marker error, int16 params
      (bit 0: tracked this frame); int32 n_skeletons, int32 n_labeled_markers,
      int32 n_force_plates, int32 n_devices (all sent as 0 here), uint32 timecode,
      uint32 timecode sub-frame, float64 timestamp (s), uint64 camera mid-exposure,
      camera data received and transmit timestamps (ticks), int16 frame params, int32 eod (0).

Decoders raise `PacketError` (a ValueError) naming what was wrong; they never read past the end.
Units: metres, quaternions as Motive sends them (x, y, z, w order on the wire).

Owner: H5 (mocap).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100

DATASET_RIGID_BODY = 1
MAX_PACKET_BYTES = 65503                 # the SDK's MAX_PACKETSIZE
SUPPORTED_MAJOR = (3, 4)

_HDR = struct.Struct("<HH")
_SERVERINFO_TAIL = struct.Struct("<4B4BQHB4B")
_RB = struct.Struct("<i7ffh")
_FRAME_TAIL = struct.Struct("<IIdQQQhi")
_FRAME_HEAD = struct.Struct("<iiii")     # frame number, marker sets (0), other markers (0), rigid bodies


class PacketError(ValueError):
    """A NatNet packet that cannot be decoded (what and where)."""


@dataclass(frozen=True)
class RigidBodyData:
    """One rigid body as it travels in FRAMEOFDATA (Motive's axes; metres)."""
    id: int
    position: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float]
    mean_error_m: float = 0.0
    tracked: bool = True


def packet(message_id: int, payload: bytes = b"") -> bytes:
    """Header + payload; ValueError when the payload does not fit a 16-bit length."""
    if len(payload) > MAX_PACKET_BYTES - _HDR.size:
        raise ValueError(f"NatNet payload of {len(payload)} bytes exceeds {MAX_PACKET_BYTES - _HDR.size}")
    return _HDR.pack(message_id, len(payload)) + payload


def split(data: bytes) -> tuple[int, bytes]:
    """(message id, payload) of a datagram; PacketError if short or the length lies."""
    if len(data) < _HDR.size:
        raise PacketError(f"datagram of {len(data)} bytes is shorter than the 4-byte header")
    mid, n = _HDR.unpack_from(data)
    if n > len(data) - _HDR.size:
        raise PacketError(f"message {mid} declares {n} payload bytes but carries {len(data) - _HDR.size}")
    return mid, bytes(data[_HDR.size:_HDR.size + n])


def check_version(version) -> tuple[int, int, int, int]:
    v = tuple(int(x) for x in version)
    if len(v) != 4 or v[0] not in SUPPORTED_MAJOR or any(not 0 <= x <= 255 for x in v) or v[:2] >= (4, 1):
        raise ValueError(f"NatNet version {version!r}: this emulation speaks 3.x and 4.0")
    return v  # type: ignore[return-value]


# ---- NAT_SERVERINFO ------------------------------------------------------------------------

def encode_server_info(data_port: int, *, app_name: str = "famdq-sitl Motive emulation",
                       app_version=(3, 0, 0, 0), natnet_version=(3, 0, 0, 0),
                       clock_hz: int = 10_000_000, multicast: bool = False,
                       group=(239, 255, 42, 99)) -> bytes:
    name = app_name.encode("utf-8")[:255].ljust(256, b"\0")
    tail = _SERVERINFO_TAIL.pack(*app_version, *check_version(natnet_version), int(clock_hz),
                                 int(data_port), 1 if multicast else 0, *group)
    return packet(NAT_SERVERINFO, name + tail)


def decode_server_info(data: bytes) -> dict:
    mid, p = split(data)
    if mid != NAT_SERVERINFO:
        raise PacketError(f"expected NAT_SERVERINFO (1), got message {mid}")
    if len(p) < 256 + _SERVERINFO_TAIL.size:
        raise PacketError(f"NAT_SERVERINFO payload of {len(p)} bytes, need {256 + _SERVERINFO_TAIL.size}")
    f = _SERVERINFO_TAIL.unpack_from(p, 256)
    return {"app_name": p[:256].split(b"\0", 1)[0].decode("utf-8", "replace"),
            "app_version": f[0:4], "natnet_version": f[4:8], "clock_hz": f[8],
            "data_port": f[9], "multicast": bool(f[10]), "group": f[11:15]}


# ---- NAT_MODELDEF --------------------------------------------------------------------------

def encode_modeldef(bodies: list[tuple[str, int]]) -> bytes:
    """Rigid-body descriptions: (name, id), no parent, zero offsets, no markers.

    Offsets are zero on purpose: libmotioncapture adds them to every streamed position.
    """
    parts = [struct.pack("<i", len(bodies))]
    for name, rb_id in bodies:
        raw = name.encode("utf-8")
        if b"\0" in raw or not raw:
            raise ValueError(f"rigid body name {name!r} must be non-empty without NUL")
        parts.append(struct.pack("<i", DATASET_RIGID_BODY) + raw + b"\0" + struct.pack("<iifffi", rb_id, -1, 0, 0, 0, 0))
    return packet(NAT_MODELDEF, b"".join(parts))


def _cstring(p: bytes, i: int, what: str) -> tuple[str, int]:
    j = p.find(b"\0", i)
    if j < 0:
        raise PacketError(f"{what}: unterminated string at byte {i}")
    return p[i:j].decode("utf-8", "replace"), j + 1


def _unpack(fmt: struct.Struct, p: bytes, i: int, what: str):
    if i + fmt.size > len(p):
        raise PacketError(f"{what}: truncated at byte {i} (need {fmt.size} more, have {len(p) - i})")
    return fmt.unpack_from(p, i), i + fmt.size


_I32 = struct.Struct("<i")
_RBDEF = struct.Struct("<iifffi")


def decode_modeldef(data: bytes) -> list[tuple[str, int]]:
    """[(name, id)] of the rigid-body datasets (NatNet 3.x); other dataset types are refused."""
    mid, p = split(data)
    if mid != NAT_MODELDEF:
        raise PacketError(f"expected NAT_MODELDEF (5), got message {mid}")
    (n,), i = _unpack(_I32, p, 0, "MODELDEF count")
    out = []
    for k in range(n):
        (kind,), i = _unpack(_I32, p, i, f"MODELDEF dataset {k} type")
        if kind != DATASET_RIGID_BODY:
            raise PacketError(f"MODELDEF dataset {k}: type {kind} not decoded here")
        name, i = _cstring(p, i, f"MODELDEF dataset {k} name")
        (rb_id, _parent, _x, _y, _z, n_markers), i = _unpack(_RBDEF, p, i, f"MODELDEF body {name!r}")
        i += n_markers * 16
        if i > len(p):
            raise PacketError(f"MODELDEF body {name!r}: marker data truncated")
        out.append((name, rb_id))
    return out


# ---- NAT_FRAMEOFDATA -----------------------------------------------------------------------

def encode_frame(frame_number: int, bodies: list[RigidBodyData], *, timestamp_s: float,
                 mid_exposure_ticks: int = 0, data_received_ticks: int = 0, transmit_ticks: int = 0,
                 timecode: int = 0, models_changed: bool = False) -> bytes:
    """FRAMEOFDATA with rigid bodies only (no marker sets, skeletons, markers, plates, devices)."""
    rows = [(b.id, *b.position, *b.quat_xyzw, b.mean_error_m, 0x01 if b.tracked else 0x00) for b in bodies]
    return encode_frame_rows(frame_number, rows, timestamp_s=timestamp_s, mid_exposure_ticks=mid_exposure_ticks,
                             data_received_ticks=data_received_ticks, transmit_ticks=transmit_ticks,
                             timecode=timecode, models_changed=models_changed)


def encode_frame_rows(frame_number: int, rows: list[tuple], *, timestamp_s: float, mid_exposure_ticks: int = 0,
                      data_received_ticks: int = 0, transmit_ticks: int = 0, timecode: int = 0,
                      models_changed: bool = False) -> bytes:
    """encode_frame of bodies given as their wire rows (id, x, y, z, qx, qy, qz, qw, mean_error_m, params with
    bit 0 = tracked): what a server building them in plain floats sends without a RigidBodyData each."""
    parts = [_FRAME_HEAD.pack(frame_number, 0, 0, len(rows))]
    pack = _RB.pack
    for row in rows:
        parts.append(pack(*row))
    parts.append(struct.pack("<iiii", 0, 0, 0, 0))  # skeletons, labeled markers, force plates, devices
    parts.append(_FRAME_TAIL.pack(timecode, 0, float(timestamp_s), mid_exposure_ticks, data_received_ticks,
                                  transmit_ticks, 0x02 if models_changed else 0x00, 0))
    return packet(NAT_FRAMEOFDATA, b"".join(parts))


def decode_frame(data: bytes) -> dict:
    """The fields of a FRAMEOFDATA this emulation (or Motive, rigid bodies only) sends."""
    mid, p = split(data)
    if mid != NAT_FRAMEOFDATA:
        raise PacketError(f"expected NAT_FRAMEOFDATA (7), got message {mid}")
    (frame_number, n_sets), i = _unpack(struct.Struct("<ii"), p, 0, "frame header")
    for k in range(n_sets):
        _, i = _cstring(p, i, f"marker set {k}")
        (n,), i = _unpack(_I32, p, i, f"marker set {k} count")
        i += 12 * n
    (n_other,), i = _unpack(_I32, p, i, "other markers")
    i += 12 * n_other
    (n_rb,), i = _unpack(_I32, p, i, "rigid body count")
    bodies = []
    for k in range(n_rb):
        f, i = _unpack(_RB, p, i, f"rigid body {k}")
        bodies.append(RigidBodyData(f[0], f[1:4], f[4:8], f[8], bool(f[9] & 0x01)))
    (n_sk,), i = _unpack(_I32, p, i, "skeleton count")
    (n_lm,), i = _unpack(_I32, p, i, "labeled marker count")
    (n_fp,), i = _unpack(_I32, p, i, "force plate count")
    (n_dev,), i = _unpack(_I32, p, i, "device count")
    if n_sk or n_lm or n_fp or n_dev:
        raise PacketError("skeletons, labeled markers, force plates and devices are not decoded here")
    f, i = _unpack(_FRAME_TAIL, p, i, "frame tail")
    return {"frame_number": frame_number, "bodies": bodies, "timecode": f[0], "timestamp_s": f[2],
            "mid_exposure_ticks": f[3], "data_received_ticks": f[4], "transmit_ticks": f[5],
            "params": f[6]}
