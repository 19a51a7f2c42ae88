"""Both emulated module FCs against MAVSDK 4.1 (native, an implementation no one here wrote),
over real loopback UDP: discovery as PX4 quadrotors, parameters (INT32 and FLOAT), attitude
telemetry, offboard start on an attitude setpoint stream, and the module leaving offboard when
the stream stops (an outage of the MAVSDK → module-2 direction)."""

import asyncio
import math
import socket
import time

import pytest

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")

from famdq_link.clock import WallClock  # noqa: E402
from famdq_link.vehicle import load_vehicle  # noqa: E402
from famdq_sitl import px4_params  # noqa: E402
from famdq_sitl.fc_runner import FCRunner  # noqa: E402
from famdq_sitl.linkemu import LinkSpec, UdpLinkProxy  # noqa: E402
from famdq_sitl.module_fc import ModuleFC  # noqa: E402


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class SwitchClock:
    """Wall time that can jump into an outage window on demand (the link's own timeline)."""
    OUTAGE_AT_S = 1.0e6

    def __init__(self):
        self._t0 = time.monotonic()
        self.offset = 0.0

    def now_s(self) -> float:
        return time.monotonic() - self._t0 + self.offset

    def cut(self) -> None:
        self.offset = self.OUTAGE_AT_S


async def _wait_for(pred, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = await pred()
        if v:
            return v
        await asyncio.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def test_mavsdk_discovers_reads_sets_streams_and_flies_offboard(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

    veh = load_vehicle()
    port = free_udp_port()
    link_clock = SwitchClock()
    proxy = UdpLinkProxy(("127.0.0.1", 0), ("127.0.0.1", port), spec=LinkSpec(latency_s=0.0),
                         spec_back=LinkSpec(latency_s=0.0, outages=((SwitchClock.OUTAGE_AT_S, 2 * SwitchClock.OUTAGE_AT_S),)),
                         clock=link_clock).start()
    fc1 = ModuleFC(1, veh, f"udpout:127.0.0.1:{port}", WallClock(), state_dir=tmp_path / "s1")
    fc2 = ModuleFC(2, veh, f"udpout:127.0.0.1:{proxy.listen_address[1]}", WallClock(), state_dir=tmp_path / "s2")
    runner = FCRunner([fc1, fc2], rate_hz=250.0).start()
    n_params = len(px4_params.PARAMS)

    async def scenario():
        mav = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            await mav.add_any_connection(f"udpin://127.0.0.1:{port}")

            async def both():
                systems = await mav.get_systems()
                ids = {await s.get_system_id(): s for s in systems if await s.has_autopilot()}
                return ids if {1, 2} <= set(ids) else None
            systems = await _wait_for(both, 10.0, "both modules discovered")
            for sid, s in systems.items():
                async def px4_quad(s=s):
                    return (await s.autopilot_type()).name == "PX4" and (await s.vehicle_type()).name == "MULTICOPTER"
                await _wait_for(px4_quad, 5.0, f"module-{sid} identified as a PX4 multicopter")

            # ---- parameters on module-1: all, INT32 and FLOAT read and set --------------------------
            param = ParamAsync(systems[1])
            allp = await param.get_all_params()
            names = {p.name for p in allp.int_params} | {p.name for p in allp.float_params}
            assert len(names) == n_params and names == set(px4_params.PARAMS)
            assert await param.get_param_int("MAV_TYPE") == 2
            assert await param.get_param_int("MAV_SYS_ID") == 1
            assert math.isclose(await param.get_param_float("FDQ_ATT_KR"), 0.06, rel_tol=1e-6)
            await param.set_param_int("COM_OBL_RC_ACT", 7)
            await param.set_param_float("FDQ_ATT_KW", 0.0075)
            assert runner.call(lambda: fc1.params["COM_OBL_RC_ACT"]) == 7
            assert math.isclose(runner.call(lambda: fc1.ctrl.k_omega), 0.0075, rel_tol=1e-6)
            assert await param.get_param_int("COM_OBL_RC_ACT") == 7

            # ---- attitude telemetry (level module: NED quaternion of a 90° heading) ----------------
            telem = TelemetryAsync(systems[2])
            await telem.set_rate_attitude_quaternion(50.0)

            async def quat():                                        # NaN until the first one arrives
                q = await telem.attitude_quaternion()
                return q if math.isfinite(q.w) else None
            q = await _wait_for(quat, 5.0, "an attitude quaternion")
            assert math.isclose(abs(q.w), math.sqrt(0.5), abs_tol=0.02) and math.isclose(abs(q.z), math.sqrt(0.5), abs_tol=0.02)

            # ---- the land detector's verdict (EXTENDED_SYS_STATE): disarmed is on the ground -------
            async def on_ground():
                return await telem.landed_state() == LandedState.ON_GROUND
            await _wait_for(on_ground, 3.0, "MAVSDK to see the disarmed module ON_GROUND")

            # ---- offboard on module-2: stream first, then start; the stream stops → it leaves ----
            off = OffboardAsync(systems[2])
            await off.set_attitude(Attitude(0.0, 0.0, 90.0, 0.1))
            await asyncio.sleep(0.6)                                 # MAVSDK re-sends at ≈20 Hz
            await off.start()
            assert runner.call(lambda: fc2.mode_name) == "OFFBOARD"

            async def in_offboard():                                 # heartbeats come at 1 Hz
                return await telem.flight_mode() == FlightMode.OFFBOARD
            await _wait_for(in_offboard, 3.0, "MAVSDK to see OFFBOARD")

            link_clock.cut()                                         # MAVSDK → module-2 goes silent
            t_cut = time.monotonic()

            async def left():
                return await telem.flight_mode() != FlightMode.OFFBOARD
            await _wait_for(left, 5.0, "module-2 to leave offboard")
            dt = time.monotonic() - t_cut
            loss_t = runner.call(lambda: fc2.params["COM_OF_LOSS_T"])
            assert loss_t - 0.05 <= dt <= loss_t + 2.5             # + up to one heartbeat period
            assert await telem.flight_mode() == FlightMode.LAND
            assert runner.call(lambda: fc2.counters["failsafe_offboard_loss"]) == 1
        finally:
            mav.destroy()

    try:
        asyncio.run(asyncio.wait_for(scenario(), 40.0))
    finally:
        runner.stop()
        proxy.close()
    assert not runner.errors
