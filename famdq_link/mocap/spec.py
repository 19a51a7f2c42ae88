"""`--mocap SPEC` → a MocapSource (CONTRACT.md: `famdq fly --mocap natnet:IP[:PORT]`).

  natnet:IP[:PORT]      OptiTrack Motive (or the SITL's emulation) through libmotioncapture;
  optitrack:IP[:PORT]   PORT = the NatNet command port (1510). Axes: Motive's y-up.
  vicon:HOST[:PORT]     Vicon DataStream (z-up). HOST[:PORT] is passed to libmotioncapture.
  qualisys:HOST         Qualisys QTM (z-up).
  vrpn:HOST[:PORT]      a VRPN server (z-up unless `axes` says otherwise).
  mock:BODIES           libmotioncapture's mock, BODIES = "name(x,y,z,qw,qx,qy,qz);..."

Bad specs raise ValueError naming the flag, the text and what is expected; nothing is opened.
(MAVLink ODOMETRY needs a connection, not a spec: build MavlinkOdometrySource directly.)

Owner: H5 (mocap).
"""

from __future__ import annotations

import ipaddress

from famdq_link.clock import Clock
from famdq_link.mocap.motioncapture_source import MotionCaptureSource
from famdq_link.mocap.source import DEFAULT_BODY_NAMES

SCHEMES = ("natnet", "optitrack", "vicon", "qualisys", "vrpn", "mock")
NATNET_COMMAND_PORT = 1510


def parse_mocap_spec(spec: str, flag: str = "--mocap") -> dict:
    """SPEC → {"kind", "hostname", "port_command"?, "options"?}; ValueError on bad input."""
    scheme, sep, rest = spec.partition(":")
    if not sep or scheme not in SCHEMES:
        raise ValueError(f"{flag} {spec!r}: write one of {', '.join(s + ':...' for s in SCHEMES)}")
    if scheme == "mock":
        return {"kind": "mock", "hostname": "", "options": {"rigid_bodies": rest} if rest else {}}
    if not rest:
        raise ValueError(f"{flag} {spec!r}: the server address is missing after '{scheme}:'")
    if scheme in ("natnet", "optitrack"):
        host, _, port_text = rest.partition(":")
        try:
            ipaddress.ip_address(host)
        except ValueError:
            raise ValueError(f"{flag} {spec!r}: the NatNet server must be an IP literal (e.g. 127.0.0.1), "
                             f"not {host!r}") from None
        port = NATNET_COMMAND_PORT
        if port_text:
            if not port_text.isdigit() or not 0 < int(port_text) <= 65535:
                raise ValueError(f"{flag} {spec!r}: port {port_text!r} must be an integer in 1..65535")
            port = int(port_text)
        return {"kind": "optitrack", "hostname": host, "port_command": port}
    return {"kind": scheme, "hostname": rest}


def open_mocap(spec: str, clock: Clock, *, body_names=DEFAULT_BODY_NAMES, axes: str | None = None,
               latency_s: float = 0.0, flag: str = "--mocap") -> MotionCaptureSource:
    """A MotionCaptureSource for SPEC (not started: call start(), then latest() in the loop)."""
    p = parse_mocap_spec(spec, flag)
    kw = {}
    if "port_command" in p:
        kw["port_command"] = p["port_command"]
    return MotionCaptureSource(p["kind"], p["hostname"], clock, body_names=body_names, axes=axes,
                               options=p.get("options"), latency_s=latency_s, **kw)
