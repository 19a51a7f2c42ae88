"""Benchmark: upload N parameters over loopback UDP (issue 5 target: 300 in ≤ 2 s).

Owner: H6. The vehicle is MAVSDK's param_server acting as an autopilot (native mavsdk 4.1, an
implementation no one here wrote) with N INT32/REAL32 parameters; the client is the real
`famdq params` engine (params_client.ParamClient): fetch all, then write all N with echo
read-back. Reports wall seconds of each phase, measured on the machine it runs on.

    python -m famdq_tools.params_bench [N]

Registered in `famdq bench` as "params_upload" (famdq_tools.bench registry; this module is
imported by famdq_tools.params_cmd, so the entry exists whenever the CLI is built).
"""

from __future__ import annotations

import asyncio
import os
import socket
import sys
import tempfile
import threading
import time

from famdq_tools.bench import benchmark


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class _MavsdkLogCounter:
    """MAVSDK's own log, counted by level instead of printed: its param server writes two warnings per
    parameter set ("Update existing params!", "Sending not extended message") — 900 lines on the
    console for one 300-parameter run. Errors are still printed, to stderr."""

    def __init__(self):
        self.counts = {"debug": 0, "info": 0, "warn": 0, "error": 0}

    def _on_line(self, level, message, file, line) -> bool:
        name = level.name.lower()
        self.counts[name] = self.counts.get(name, 0) + 1
        if name == "error":
            print(f"mavsdk: {message} ({file}:{line})", file=sys.stderr)
        return True                          # handled: MAVSDK prints nothing itself

    def subscribe(self) -> None:
        from mavsdk.logging import log_subscribe
        log_subscribe(self._on_line)

    def unsubscribe(self) -> None:
        from mavsdk.logging import log_unsubscribe
        log_unsubscribe()


def bench_params_upload(n: int = 300, window: int = 16) -> dict:
    """Upload n parameters (half INT32, half REAL32, every value changed) to a MAVSDK autopilot.

    Returns {"n", "discover_s", "fetch_s", "write_s", "total_s", "confirmed", "messages_sent",
    "mavsdk_log": lines of MAVSDK's own log by level (counted, not printed; errors go to stderr)}.
    MAVSDK writes under HOME: HOME points at a temporary directory for the run.
    """
    from mavsdk.asyncio import Configuration, Mavsdk
    from mavsdk.asyncio.plugins.param_server import ParamServerAsync

    from famdq_link.mavlink import open_connection
    from famdq_tools.params_client import GCS_COMPID, GCS_SYSID, ParamClient

    mavsdk_log = _MavsdkLogCounter()
    old_home = os.environ.get("HOME")
    home = tempfile.TemporaryDirectory(prefix="famdq-bench-")
    os.environ["HOME"] = home.name
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    port = _free_port()
    state = {}

    def call(coro, timeout=30):
        return asyncio.run_coroutine_threadsafe(coro, loop).result(timeout)

    async def start():
        state["mav"] = Mavsdk(Configuration.create_manual(1, 1, True))
        await state["mav"].add_any_connection(f"udpin://127.0.0.1:{port}")
        server = ParamServerAsync(await state["mav"].server_component(0))
        await server.set_protocol(False)
        for i in range(n):
            if i % 2:
                await server.provide_param_float(f"BENCH_F{i:03d}", float(i))
            else:
                await server.provide_param_int(f"BENCH_I{i:03d}", i)

    async def stop():
        state["mav"].destroy()

    mav = None
    try:
        mavsdk_log.subscribe()
        call(start())
        mav = open_connection(f"udpout:127.0.0.1:{port}", source_system=GCS_SYSID, source_component=GCS_COMPID)
        client = ParamClient(mav, window=window)
        t0 = time.perf_counter()
        client.wait_vehicle(10.0)
        t1 = time.perf_counter()
        remote = client.fetch_all()
        t2 = time.perf_counter()
        items = [(p.name, p.value + 1000 if p.type == "INT32" else p.value + 0.5, p.type) for p in remote.values()]
        res = client.write(items)
        t3 = time.perf_counter()
        return {"n": n, "discover_s": t1 - t0, "fetch_s": t2 - t1, "write_s": t3 - t2, "total_s": t3 - t0,
                "fetch_and_write_s": t3 - t1, "confirmed": len(res.confirmed), "failed": len(res.failed),
                "messages_sent": res.messages_sent, "mavsdk_log": dict(mavsdk_log.counts)}
    finally:
        if mav is not None:
            mav.close()
        try:
            call(stop())
        finally:
            loop.call_soon_threadsafe(loop.stop)
            thread.join(5)
            mavsdk_log.unsubscribe()
            if old_home is None:
                os.environ.pop("HOME", None)
            else:
                os.environ["HOME"] = old_home
            home.cleanup()


@benchmark("params_upload")
def bench_figures() -> dict:
    """`famdq bench` entry: 300 parameters, discovery excluded from the upload figure."""
    r = bench_params_upload(300)
    return {"upload_300_s": (r["fetch_and_write_s"], "s"), "write_300_s": (r["write_s"], "s"),
            "fetch_300_s": (r["fetch_s"], "s"), "discover_s": (r["discover_s"], "s"),
            "confirmed": (float(r["confirmed"]), "params"), "messages_sent": (float(r["messages_sent"]), "msgs"),
            "mavsdk_warnings": (float(r["mavsdk_log"]["warn"]), "lines")}


if __name__ == "__main__":
    result = bench_params_upload(int(sys.argv[1]) if len(sys.argv) > 1 else 300)
    print(" ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in result.items()))
