"""Lean receive bookkeeping for pymavlink mavfiles: `post_message` and the UDP `recv_msg` (issues 3, 4).

Owner: S2-A. `mavutil.mavfile.post_message` costs ≈ 5 µs a frame here: per-type `messages`, sequence-loss
counters, timestamps, heartbeat/parameter state, hooks. `LeanPostMixin.post_message` keeps exactly the
same state for the frames a flight receives at rate and hands everything else to pymavlink's own:

  lean (same effect as pymavlink's): `msg._posted`, `msg._timestamp`, `uptime` (from `usec` /
    `time_boot_ms`), `sysid_state[src].messages[type]`, `last_seq`, `mav_loss`, `mav_count`, `timestamp`;
  pymavlink's path: HEARTBEAT, HIGH_LATENCY2, PARAM_VALUE, GPS_RAW_INT (they update flight mode, armed
    state, params, HOME), BAD_DATA and unknown ids, signed frames (link-id adoption), the radio's
    (3, D) frames, instance-field messages, any `message_hooks`, log replay (`_timestamp` set).

What our code reads of a mavfile (grep of famdq_link/, sitl/, tools/, tests/): `recv_match` (which
evaluates conditions against `sysid_state[…].messages`), `mav_loss`, `clients`; all kept.

`FastUdp` is pymavlink's `mavudp` with that post_message and `recv_msg` through
famdq_link.mavlink.fastparse (same messages as `mav.parse_char`): `famdq fly` and `famdq sitl serve`
open their UDP links as FastUdp through famdq_link.mavlink.open_connection.
"""

from __future__ import annotations

import os
import time

os.environ["MAVLINK20"] = "1"  # before importing mavutil (FACTS.md)

from pymavlink import mavutil  # noqa: E402

from famdq_link.mavlink import fastparse  # noqa: E402

_FULL_TYPES = frozenset(("HEARTBEAT", "HIGH_LATENCY2", "PARAM_VALUE", "GPS_RAW_INT", "BAD_DATA"))
_RADIO = (ord("3"), ord("D"))
_post_full = mavutil.mavfile.post_message
_mavfile_state = mavutil.mavfile_state
_now = time.time


class LeanPostMixin:
    """Put before a mavutil.mavfile subclass whose post_message is mavfile's own (module docstring)."""

    def post_message(self, msg):
        d = msg.__dict__
        if "_posted" in d:
            return
        m_type = d.get("_type")
        if (m_type in _FULL_TYPES or d.get("_signed") or d.get("_instance_field") is not None
                or self.message_hooks or self._timestamp is not None or m_type is None or m_type.startswith("UNKNOWN_")):
            return _post_full(self, msg)
        h = d["_header"]
        src, comp = h.srcSystem, h.srcComponent
        if (src, comp) == _RADIO or h.msgId < 0:
            return _post_full(self, msg)
        msg._posted = True
        t = msg._timestamp = _now()
        if "usec" in d:
            self.uptime = msg.usec * 1.0e-6
        if "time_boot_ms" in d:
            self.uptime = msg.time_boot_ms * 1.0e-3
        state = self.sysid_state.get(src)
        if state is None:
            state = self.sysid_state[src] = _mavfile_state()
        state.messages[m_type] = msg
        key = (src, comp)
        last = self.last_seq.get(key, -1)
        seq = h.seq
        if last != -1 and (last + 1) % 256 != seq:
            self.mav_loss += (seq - last - 1) % 256
        self.last_seq[key] = seq
        self.mav_count += 1
        self.timestamp = t


class FastUdp(LeanPostMixin, mavutil.mavudp):
    """mavutil.mavudp with the lean post_message and fastparse in recv_msg (module docstring).
    Construct as mavudp: FastUdp("HOST:PORT", input=..., source_system=..., source_component=...)."""

    def recv_msg(self):
        """pymavlink's mavudp.recv_msg (one datagram read, one message parsed, the rest buffered)."""
        self.pre_message()
        s = self.recv()
        if s and self.first_byte:
            self.auto_mavlink_version(s)
        m = fastparse.parse_char(self.mav, s)
        if m is not None:
            self.post_message(m)
        return m
