"""`famdq params` against MAVSDK's param_server acting as an autopilot (an implementation no one
here wrote), over real loopback UDP: upload, read back, diff, dry-run, download, INT32 and FLOAT,
every bad-file kind, both modules in one call, and an outage in the middle of an upload."""

import asyncio
import os
import socket
import threading

import pytest

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")

from famdq_link.cli import main as famdq  # noqa: E402
from famdq_link.params_file import read_params_file, to_float32  # noqa: E402

BASE = {  # name: value (int → INT32, float → REAL32), a PX4-like slice
    "MAV_TYPE": 2, "SYS_AUTOSTART": 4001, "COM_RC_IN_MODE": 3, "EKF2_EV_CTRL": 0,
    "MC_ROLL_P": 4.0, "MC_YAW_WEIGHT": 0.4, "COM_OF_LOSS_T": 1.0, "THR_MDL_FAC": 0.0,
    "XTRA_INT": -123456789, "XTRA_REAL": 1.5e-3,
}


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class MavsdkAutopilot:
    """MAVSDK (native) as an autopilot with a param_server, on its own asyncio thread."""

    def __init__(self, sysid: int, params: dict):
        from mavsdk.asyncio import Configuration, Mavsdk
        from mavsdk.asyncio.plugins.param_server import ParamServerAsync
        self.sysid, self.port = sysid, free_udp_port()
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()

        async def start():
            self.mav = Mavsdk(Configuration.create_manual(sysid, 1, True))
            await self.mav.add_any_connection(f"udpin://127.0.0.1:{self.port}")
            self.server = ParamServerAsync(await self.mav.server_component(0))
            await self.server.set_protocol(False)
        self.call(start())
        self.provide(params)

    def call(self, coro, timeout=20):
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)

    def provide(self, params: dict):
        async def go():
            for name, value in params.items():
                if isinstance(value, int):
                    await self.server.provide_param_int(name, value)
                else:
                    await self.server.provide_param_float(name, value)
        self.call(go())

    def values(self) -> dict:
        allp = self.call(self.server.retrieve_all_params())
        out = {p.name: p.value for p in allp.int_params}
        out.update({p.name: p.value for p in allp.float_params})
        return out

    def close(self):
        async def stop():
            self.mav.destroy()
        try:
            self.call(stop())
        finally:
            self.loop.call_soon_threadsafe(self.loop.stop)
            self.thread.join(5)


class Relay:
    """Loopback UDP relay tool ⇄ autopilot that can black out after N PARAM_SET frames."""

    PARAM_SET = 23

    def __init__(self, far_port: int, blackout_after_sets: int | None = None):
        self.near = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.near.bind(("127.0.0.1", 0))
        self.far = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.far.bind(("127.0.0.1", 0))
        self.port, self.far_addr = self.near.getsockname()[1], ("127.0.0.1", far_port)
        self.blackout_after, self.sets, self.dark = blackout_after_sets, 0, False
        self.peer, self.stop = None, threading.Event()
        for s in (self.near, self.far):
            s.settimeout(0.05)
        self.threads = [threading.Thread(target=self._pump, args=(up,), daemon=True) for up in (True, False)]
        for t in self.threads:
            t.start()

    def _pump(self, up: bool):
        src = self.near if up else self.far
        while not self.stop.is_set():
            try:
                data, addr = src.recvfrom(65535)
            except (socket.timeout, OSError):
                continue
            if up:
                self.peer = addr
                for i in range(len(data) - 9):       # count MAVLink 2 PARAM_SET frames
                    if data[i] == 0xFD and int.from_bytes(data[i + 7:i + 10], "little") == self.PARAM_SET:
                        self.sets += 1
                        break
                if self.blackout_after is not None and self.sets > self.blackout_after:
                    self.dark = True
            if self.dark:
                continue
            try:
                (self.far.sendto(data, self.far_addr) if up else self.peer and self.near.sendto(data, self.peer))
            except OSError:
                pass

    def close(self):
        self.stop.set()
        for t in self.threads:
            t.join(2)
        self.near.close()
        self.far.close()


@pytest.fixture(scope="module")
def home(tmp_path_factory):
    old = os.environ.get("HOME")
    os.environ["HOME"] = str(tmp_path_factory.mktemp("home"))
    yield
    if old is None:
        os.environ.pop("HOME", None)
    else:
        os.environ["HOME"] = old


@pytest.fixture(scope="module")
def ap2(home):
    ap = MavsdkAutopilot(2, BASE)
    yield ap
    ap.close()


@pytest.fixture
def vehicle(ap2):
    ap2.provide(BASE)              # every test starts from the same values
    return ap2


def conn(ap) -> str:
    return f"udpout:127.0.0.1:{ap.port}"


def write(path, lines):
    path.write_text("# test file\n" + "".join(line + "\n" for line in lines))
    return path


GOOD = ["2\t1\tMAV_TYPE\t2\t6", "2\t1\tCOM_RC_IN_MODE\t4\t6", "2\t1\tEKF2_EV_CTRL\t11\t6",
        "2\t1\tMC_ROLL_P\t6.5\t9", "2\t1\tMC_YAW_WEIGHT\t0.0\t9", "2\t1\tXTRA_INT\t-7\t6", "2\t1\tXTRA_REAL\t0.25\t9"]


def test_upload_writes_int32_and_float_reads_back_and_keeps_a_backup(vehicle, tmp_path, capsys):
    f = write(tmp_path / "m2.params", GOOD)
    assert famdq(["params", "upload", "--connect", conn(vehicle), "--file", str(f)]) == 0
    out = capsys.readouterr().out
    assert "system 2: 6 changed, 1 already matched, 0 failed" in out
    v = vehicle.values()
    assert (v["COM_RC_IN_MODE"], v["EKF2_EV_CTRL"], v["XTRA_INT"]) == (4, 11, -7)
    assert v["MC_ROLL_P"] == 6.5 and v["MC_YAW_WEIGHT"] == 0.0 and v["XTRA_REAL"] == 0.25
    assert v["SYS_AUTOSTART"] == 4001                       # not in the file: left alone
    backups = list(tmp_path.glob("m2.params.backup-2-*.params"))
    assert len(backups) == 1
    old = {e.name: e.value for e in read_params_file(backups[0]).entries}
    assert old["COM_RC_IN_MODE"] == 3 and old["MC_ROLL_P"] == 4.0 and old["XTRA_INT"] == -123456789
    assert old.keys() == BASE.keys()
    # a second run finds everything in place and writes nothing
    assert famdq(["params", "upload", "--connect", conn(vehicle), "--file", str(f)]) == 0
    assert "nothing to change, 7 already match" in capsys.readouterr().out


def test_two_column_file_takes_types_from_the_vehicle(vehicle, tmp_path, capsys):
    f = tmp_path / "m.txt"
    f.write_text("SYS_AUTOSTART,4002\nTHR_MDL_FAC,0.3\n")
    assert famdq(["params", "upload", "--connect", conn(vehicle), "--file", str(f)]) == 0
    v = vehicle.values()
    assert v["SYS_AUTOSTART"] == 4002 and v["THR_MDL_FAC"] == pytest.approx(to_float32(0.3))


def test_dry_run_and_diff_print_the_changes_and_write_nothing(vehicle, tmp_path, capsys):
    f = write(tmp_path / "m2.params", GOOD)
    assert famdq(["params", "upload", "--dry-run", "--connect", conn(vehicle), "--file", str(f)]) == 0
    out = capsys.readouterr().out
    assert "6 would change, 1 already match" in out and "COM_RC_IN_MODE" in out and "-> 4" in out
    assert famdq(["params", "diff", "--exit-code", "--connect", conn(vehicle), "--file", str(f)]) == 3   # differ
    assert "6 differ" in capsys.readouterr().out
    assert vehicle.values()["COM_RC_IN_MODE"] == 3
    assert not list(tmp_path.glob("*.backup-*"))


def test_download_then_diff_files(vehicle, tmp_path, capsys):
    out_file = tmp_path / "down.params"
    assert famdq(["params", "download", "--connect", conn(vehicle), "--file", str(out_file)]) == 0
    pf = read_params_file(out_file)
    got = {e.name: (e.value, e.type, e.sysid) for e in pf.entries}
    assert got["XTRA_INT"] == (-123456789, "INT32", 2)      # byte-wise INT32 decoded
    assert got["SYS_AUTOSTART"] == (4001, "INT32", 2)
    assert got["XTRA_REAL"] == (to_float32(1.5e-3), "REAL32", 2)
    assert len(got) == len(BASE)
    f = write(tmp_path / "m2.params", GOOD)
    assert famdq(["params", "diff", "--file", str(out_file), "--file", str(f)]) == 0      # compared: exit 0
    assert famdq(["params", "diff", "--exit-code", "--file", str(out_file), "--file", str(f)]) == 3
    assert "6 differ, 1 same, 3 only in the first, 0 only in the second" in capsys.readouterr().out


@pytest.mark.parametrize("line, words", [
    ("2\t1\tNO_SUCH_PARAM\t1\t6", "has no parameter NO_SUCH_PARAM"),
    ("2\t1\tTHR_MDL_FAC\t0\t6", "type INT32 in the file, but the vehicle's THR_MDL_FAC is REAL32"),
    ("1\t1\tTHR_MDL_FAC\t0.3\t9", "line is for system 1, but the vehicle is system 2"),
    ("2\t1\tCOM_OF_LOSS_T\t99.0\t9", "above the maximum 60.0"),
    ("2\t1\tXTRA_INT\t1\t6\t3", "5 columns"),           # file errors: before any link is opened
    ("2\t1\tMAV_TYPE\t2\t6", "duplicate"),
])
def test_bad_file_exits_2_naming_the_line_and_writes_nothing(vehicle, tmp_path, capsys, line, words):
    f = write(tmp_path / "bad.params", GOOD + [line])
    assert famdq(["params", "upload", "--connect", conn(vehicle), "--file", str(f)]) == 2
    err = capsys.readouterr().err
    assert words in err and f"bad.params:{len(GOOD) + 2}" in err
    assert vehicle.values()["COM_RC_IN_MODE"] == 3           # nothing written, not even the good lines
    assert not list(tmp_path.glob("*.backup-*"))


def test_outage_mid_upload_reports_keeps_backup_and_a_rerun_finishes(home, tmp_path, capsys):
    many = {f"BULK_{i:03d}": i for i in range(60)}
    vehicle = MavsdkAutopilot(2, many)        # MAVSDK takes no new parameter once the list was served
    relay = Relay(vehicle.port, blackout_after_sets=20)
    try:
        f = write(tmp_path / "bulk.params", [f"2\t1\t{n}\t{v + 1000}\t6" for n, v in many.items()])
        try:
            rc = famdq(["params", "upload", "--retries", "1", "--link-timeout", "1",
                        "--connect", f"udpout:127.0.0.1:{relay.port}",
                        "--file", str(f)])
            captured = capsys.readouterr()
            assert rc == 1
            assert "lost" in captured.err and "rerun the same command to finish" in captured.err
            v = vehicle.values()
            written = [n for n in many if v[n] == many[n] + 1000]
            assert 0 < len(written) < len(many)               # some, not all
            backups = list(tmp_path.glob("bulk.params.backup-2-*.params"))
            assert len(backups) == 1
            assert {e.name: e.value for e in read_params_file(backups[0]).entries}["BULK_059"] == 59
        finally:
            relay.close()
        assert famdq(["params", "upload", "--connect", conn(vehicle), "--file", str(f)]) == 0
        out = capsys.readouterr().out
        assert f"{len(many) - len(written)} changed, {len(written)} already matched, 0 failed" in out
        v = vehicle.values()
        assert all(v[n] == many[n] + 1000 for n in many)
    finally:
        vehicle.close()


def test_both_modules_in_one_call(vehicle, tmp_path, capsys):
    ap1 = MavsdkAutopilot(1, BASE)
    try:
        f1 = write(tmp_path / "m1.params", [g.replace("2\t1\t", "1\t1\t", 1) for g in GOOD])
        f2 = write(tmp_path / "m2.params", GOOD[:2])
        rc = famdq(["params", "upload", "--connect", conn(ap1), "--file", str(f1),
                    "--connect", conn(vehicle), "--file", str(f2)])
        out = capsys.readouterr().out
        assert rc == 0, out
        assert "system 1: 6 changed" in out and "system 2: 1 changed" in out
        assert ap1.values()["EKF2_EV_CTRL"] == 11 and vehicle.values()["EKF2_EV_CTRL"] == 0
        # files swapped: module 1's file names system 1 but the link is system 2 → exit 2, nothing written
        vehicle.provide(BASE)
        ap1.provide(BASE)
        rc = famdq(["params", "upload", "--timeout", "1.5", "--connect", conn(vehicle), "--file", str(f1),
                    "--connect", conn(ap1), "--file", str(f2)])
        assert rc == 2
        assert "system" in capsys.readouterr().err
        assert ap1.values()["EKF2_EV_CTRL"] == 0 and vehicle.values()["COM_RC_IN_MODE"] == 3
    finally:
        ap1.close()


def test_no_vehicle_is_a_runtime_failure(home, tmp_path, capsys):
    f = write(tmp_path / "m.params", GOOD)
    rc = famdq(["params", "upload", "--timeout", "0.5", "--connect", f"udpout:127.0.0.1:{free_udp_port()}", "--file", str(f)])
    assert rc == 1
    assert "no HEARTBEAT" in capsys.readouterr().err


def test_upload_benchmark_runs_and_confirms_every_parameter(home, capfd):
    from famdq_tools.params_bench import bench_params_upload
    r = bench_params_upload(40)
    assert (r["confirmed"], r["failed"], r["n"]) == (40, 0, 40)
    assert r["write_s"] < 10.0              # bounded, not a timing assert (the machine is shared)
    # MAVSDK's param server logs two warnings per set: counted, not printed into `famdq bench`'s table
    out = capfd.readouterr()
    assert r["mavsdk_log"]["warn"] >= 40 and "|Warn" not in out.out + out.err, out.out[-500:]
