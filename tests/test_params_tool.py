"""`famdq params` engine: the upload plan (pure), backups and argument errors, then the whole tool
against the SITL's emulated PX4 module FCs (famdq_sitl.module_fc) over real loopback UDP —
upload of firmware_params/, read-back, diff, dry-run, download, refusal, signing, both modules,
an outage mid-upload."""

import datetime as dt
import socket
import threading

import pytest

from famdq_link.cli import main as famdq
from famdq_link.clock import WallClock
from famdq_link.config import ConfigError
from famdq_link.params_file import parse_params_text, read_params_file, to_float32
from famdq_link.vehicle import load_vehicle
from famdq_sitl import px4_params
from famdq_tools.params_cmd import backup_path
from famdq_tools.params_plan import RemoteParam, diff_files, format_plan, plan_upload

REMOTE = {
    "MC_ROLL_P": RemoteParam("MC_ROLL_P", 4.0, "REAL32", 0),
    "COM_RC_IN_MODE": RemoteParam("COM_RC_IN_MODE", 3, "INT32", 1),
    "MAV_TYPE": RemoteParam("MAV_TYPE", 2, "INT32", 2),
    "OTHER": RemoteParam("OTHER", 7, "INT32", 3),
}


# ---- the plan: pure --------------------------------------------------------------------------
def test_plan_splits_changes_matches_and_vehicle_only():
    pf = parse_params_text("1\t1\tMC_ROLL_P\t6.5\t9\n1\t1\tCOM_RC_IN_MODE\t4\t6\n1\t1\tMAV_TYPE\t2\t6\n", "f.params")
    plan = plan_upload(pf, REMOTE, 1, declared=px4_params.PARAMS)
    assert plan.ok
    assert [(c.name, c.old, c.new, c.line) for c in plan.changes] == [("MC_ROLL_P", 4.0, 6.5, 1), ("COM_RC_IN_MODE", 3, 4, 2)]
    assert plan.unchanged == ["MAV_TYPE"] and plan.vehicle_only == ["OTHER"]
    assert "2 would change, 1 already match, 1 on the vehicle not in the file" in format_plan(plan)[0]


def test_plan_collects_every_error_with_its_line():
    text = ("1\t1\tMC_ROLL_P\t60\t9\n"        # above PX4's max 12
            "2\t1\tMAV_TYPE\t2\t6\n"          # another system's line
            "1\t1\tNOPE\t1\t6\n"              # not on the vehicle
            "1\t1\tCOM_RC_IN_MODE\t4.0\t9\n"  # type mismatch
            "1\t1\tOTHER\t99\t6\n")           # not declared: no range check, fine
    plan = plan_upload(parse_params_text(text, "f.params"), REMOTE, 1, declared=px4_params.PARAMS)
    assert [(e.line, e.key) for e in plan.errors] == [(1, "MC_ROLL_P"), (2, "MAV_TYPE"), (3, "NOPE"), (4, "COM_RC_IN_MODE")]
    assert all(isinstance(e, ConfigError) and e.path == "f.params" for e in plan.errors)
    assert [c.name for c in plan.changes] == ["OTHER"]
    # a foreign autopilot: the declared PX4 ranges do not apply
    plan = plan_upload(parse_params_text("1\t1\tMC_ROLL_P\t60\t9\n"), REMOTE, 1, declared=None)
    assert plan.ok and plan.changes[0].new == 60.0


def test_plan_two_column_values_take_the_vehicles_type():
    pf = parse_params_text("MC_ROLL_P 5\nCOM_RC_IN_MODE 4\nMAV_TYPE 2.5\n")
    plan = plan_upload(pf, REMOTE, 1, declared=px4_params.PARAMS)
    assert [(c.name, c.new, type(c.new)) for c in plan.changes] == [("MC_ROLL_P", 5.0, float), ("COM_RC_IN_MODE", 4, int)]
    assert [e.key for e in plan.errors] == ["MAV_TYPE"] and "integer" in plan.errors[0].reason


def test_float32_rounding_counts_as_a_match():
    pf = parse_params_text("1\t1\tMC_ROLL_P\t0.1\t9\n")
    remote = {"MC_ROLL_P": RemoteParam("MC_ROLL_P", to_float32(0.1), "REAL32", 0)}
    assert plan_upload(pf, remote, 1).unchanged == ["MC_ROLL_P"]


def test_file_diff():
    a = parse_params_text("A 1\nB 2.5\nC 3\n")
    b = parse_params_text("1\t1\tA\t1\t6\n1\t1\tB\t2.75\t9\n1\t1\tD\t4\t6\n")
    d = diff_files(a, b)
    assert d.same == ["A"] and d.differ == [("B", 2.5, 2.75, "REAL32")] and d.only_a == ["C"] and d.only_b == ["D"]


def test_backup_name_never_overwrites(tmp_path):
    f = tmp_path / "module1.params"
    now = dt.datetime(2026, 12, 13, 10, 20, 30, tzinfo=dt.timezone.utc)
    first = backup_path(f, 1, now)
    assert first.name == "module1.params.backup-1-20261213T102030Z.params"
    first.write_text("x")
    assert backup_path(f, 1, now) != first


@pytest.mark.parametrize("argv, words", [
    (["params", "upload", "--file", "x.params"], "--connect"),
    (["params", "upload", "--connect", "udpin:127.0.0.1:0"], "one file per connection"),
    (["params", "diff", "--file", "a"], "two files"),
    (["params", "upload", "--connect", "bogus", "--file", "F"], "bad MAVLink connection"),
    (["params", "upload", "--connect", "udpin:127.0.0.1:0", "--file", "F", "--signing-key", "/nonexistent/k"], "signing key"),
    (["params", "upload", "--connect", "udpin:127.0.0.1:0", "--file", "/nonexistent/f.params"], "cannot read"),
])
def test_bad_arguments_exit_2(argv, words, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "F").write_text("A 1\n")
    assert famdq(argv) == 2
    assert words in capsys.readouterr().err


def test_file_diff_exit_codes(tmp_path, capsys):
    """CONTRACT's codes (0 compared, 2 bad input); --exit-code adds 3 when a value or a name differs."""
    a, b, c = tmp_path / "a.params", tmp_path / "b.params", tmp_path / "c.params"
    a.write_text("A 1\nB 2.5\n")
    b.write_text("1\t1\tA\t1\t6\n1\t1\tB\t2.5\t9\n")
    c.write_text("A 1\n")
    assert famdq(["params", "diff", "--file", str(a), "--file", str(b)]) == 0
    assert "0 differ, 2 same" in capsys.readouterr().out
    assert famdq(["params", "diff", "--exit-code", "--file", str(a), "--file", str(b)]) == 0
    b.write_text("1\t1\tA\t1\t6\n1\t1\tB\t2.75\t9\n")
    assert famdq(["params", "diff", "--file", str(a), "--file", str(b)]) == 0
    assert "1 differ" in capsys.readouterr().out
    assert famdq(["params", "diff", "--exit-code", "--file", str(a), "--file", str(b)]) == 3
    assert famdq(["params", "diff", "--exit-code", "--file", str(a), "--file", str(c)]) == 3   # B only in the first
    assert famdq(["params", "diff", "--exit-code", "--file", str(a), "--file", str(tmp_path / "missing.params")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_diff_without_a_vehicle_is_a_run_time_failure_not_a_difference(tmp_path, capsys):
    f = tmp_path / "m.params"
    f.write_text("MC_ROLL_P 5\n")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:   # a port nobody answers on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert famdq(["params", "diff", "--timeout", "0.3", "--connect", f"udpout:127.0.0.1:{port}", "--file", str(f), "--exit-code"]) == 1
    assert "no HEARTBEAT" in capsys.readouterr().err


@pytest.mark.parametrize("action, own, foreign", [
    ("upload", ["--dry-run", "--backup", "backup", "read back"], []),
    ("download", ["Fetch every parameter"], ["--dry-run", "--backup"]),
    ("diff", ["--exit-code", "3 when the values differ", "--verbose"], ["--dry-run", "--backup"]),
])
def test_each_action_has_its_own_help(action, own, foreign, capsys):
    with pytest.raises(SystemExit) as e:
        famdq(["params", action, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: famdq params {action} ")
    assert all(w in out for w in own + ["--connect", "--file"]), out
    assert not any(w in out for w in foreign), out


# ---- against the emulated PX4 module FCs ----------------------------------------------------
VEH = load_vehicle()


class Rig:
    """Module FCs (booted from PX4 defaults) on a runner thread, each listening on loopback UDP."""

    def __init__(self, tmp_path, sysids=(1,), signing_key=None):
        from famdq_link.mavlink import local_port
        from famdq_sitl.fc_runner import FCRunner
        from famdq_sitl.module_fc import ModuleFC
        boot = tmp_path / "defaults.params"
        boot.write_text("# PX4 defaults only\n")
        self.fcs = [ModuleFC(s, VEH, "udpin:127.0.0.1:0", WallClock(), params_path=boot, state_dir=tmp_path / "state",
                             signing_key=signing_key) for s in sysids]
        self.conns = [f"udpout:127.0.0.1:{local_port(fc.link)}" for fc in self.fcs]
        self.runner = FCRunner(self.fcs).start()

    def value(self, i, name):
        return self.runner.call(lambda: self.fcs[i].params[name])

    def close(self):
        self.runner.stop()
        assert not self.runner.errors, self.runner.errors


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path)
    yield r
    r.close()


def _copy(src, dst):
    dst.write_text(src.read_text())
    return dst


def test_firmware_params_onto_a_fresh_module_then_everything_matches(rig, tmp_path, capsys):
    f = _copy(px4_params.firmware_params_path(1), tmp_path / "module1.params")
    assert famdq(["params", "diff", "--exit-code", "--connect", rig.conns[0], "--file", str(f)]) == 3   # differ
    n_diff = int(capsys.readouterr().out.split("system 1: ")[1].split(" differ")[0])
    assert n_diff > 30
    assert famdq(["params", "upload", "--dry-run", "--connect", rig.conns[0], "--file", str(f)]) == 0
    assert f"{n_diff} would change" in capsys.readouterr().out
    assert rig.value(0, "COM_RC_IN_MODE") == 3                           # dry run wrote nothing
    assert famdq(["params", "upload", "--connect", rig.conns[0], "--file", str(f)]) == 0
    assert f"system 1: {n_diff} changed" in capsys.readouterr().out
    assert famdq(["params", "diff", "--connect", rig.conns[0], "--file", str(f)]) == 0      # now the same
    assert "system 1: 0 differ" in capsys.readouterr().out
    want = px4_params.module_values(1)
    for e in read_params_file(f).entries:                                # INT32 and REAL32, as declared
        assert rig.value(0, e.name) == want[e.name], e.name
    assert rig.value(0, "SYS_AUTOSTART") == 4001 and rig.value(0, "FDQ_ATT_KR") == to_float32(0.06)
    (backup,) = tmp_path.glob("module1.params.backup-1-*.params")
    assert {e.name: e.value for e in read_params_file(backup).entries}["COM_RC_IN_MODE"] == 3
    # download: the module now equals module_values(1), every declared parameter present
    down = tmp_path / "down.params"
    assert famdq(["params", "download", "--connect", rig.conns[0], "--file", str(down)]) == 0
    got = {e.name: e.value for e in read_params_file(down).entries}
    assert list(got) == list(px4_params.PARAMS) and got == want
    assert famdq(["params", "upload", "--connect", rig.conns[0], "--file", str(f)]) == 0
    assert "nothing to change" in capsys.readouterr().out


def test_refused_values_are_reported_as_failed(rig, tmp_path, capsys):
    # C-cast INT32 to a byte-wise PX4: 4 arrives as the bits of 4.0 (1082130432), out of range → refused
    f = tmp_path / "m.params"
    f.write_text("1\t1\tCOM_RC_IN_MODE\t4\t6\n1\t1\tMC_ROLL_P\t6.5\t9\n")
    rc = famdq(["params", "upload", "--encoding", "ccast", "--retries", "1", "--connect", rig.conns[0], "--file", str(f)])
    out = capsys.readouterr().out
    assert rc == 1
    assert "COM_RC_IN_MODE" in out and "FAILED: vehicle kept" in out and "1 changed" in out
    assert "it said:" in out                                             # the FC's STATUSTEXT reason
    assert rig.value(0, "COM_RC_IN_MODE") == 3 and rig.value(0, "MC_ROLL_P") == 6.5


def test_signed_link(tmp_path, capsys):
    key_hex = "a5" * 32
    key_file = tmp_path / "key.hex"
    key_file.write_text(key_hex + "\n")
    rig = Rig(tmp_path, signing_key=bytes.fromhex(key_hex))
    try:
        f = tmp_path / "m.params"
        f.write_text("1\t1\tMC_ROLL_P\t6.5\t9\n")
        assert famdq(["params", "upload", "--signing-key", str(key_file), "--connect", rig.conns[0], "--file", str(f)]) == 0
        assert rig.value(0, "MC_ROLL_P") == 6.5
        f.write_text("1\t1\tMC_ROLL_P\t7.5\t9\n")
        # unsigned: the heartbeat gets through, the parameter requests are dropped → runtime failure
        rc = famdq(["params", "upload", "--retries", "1", "--connect", rig.conns[0], "--file", str(f)])
        assert rc == 1 and "sent no parameters" in capsys.readouterr().err
        assert rig.value(0, "MC_ROLL_P") == 6.5
    finally:
        rig.close()


def test_both_modules_from_firmware_params(tmp_path, capsys):
    rig = Rig(tmp_path, sysids=(1, 2))
    try:
        f1 = _copy(px4_params.firmware_params_path(1), tmp_path / "module1.params")
        f2 = _copy(px4_params.firmware_params_path(2), tmp_path / "module2.params")
        # swapped files: nothing may be written to either module
        rc = famdq(["params", "upload", "--timeout", "1", "--connect", rig.conns[0], "--file", str(f2),
                    "--connect", rig.conns[1], "--file", str(f1)])
        assert rc == 2 and rig.value(0, "MAV_TYPE") == 0 and rig.value(1, "MAV_TYPE") == 0
        capsys.readouterr()
        assert famdq(["params", "upload", "--connect", rig.conns[0], "--file", str(f1),
                      "--connect", rig.conns[1], "--file", str(f2)]) == 0
        assert rig.value(0, "PWM_AUX_FUNC1") == 301 and rig.value(1, "PWM_AUX_FUNC1") == 0
        assert rig.value(0, "MAV_TYPE") == 2 and rig.value(1, "MAV_TYPE") == 2
    finally:
        rig.close()


class BlackoutRelay:
    """Loopback UDP relay that goes dark after `after` PARAM_SET frames (MAVLink 2 msgid 23)."""

    def __init__(self, far_port, after):
        self.near, self.far = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
        for s in (self.near, self.far):
            s.bind(("127.0.0.1", 0))
            s.settimeout(0.05)
        self.port, self.far_addr, self.after, self.sets, self.peer = self.near.getsockname()[1], ("127.0.0.1", far_port), after, 0, None
        self.stop = threading.Event()
        self.threads = [threading.Thread(target=self._pump, args=(up,), daemon=True) for up in (True, False)]
        for t in self.threads:
            t.start()

    def _pump(self, up):
        src = self.near if up else self.far
        while not self.stop.is_set():
            try:
                data, addr = src.recvfrom(65535)
            except (socket.timeout, OSError):
                continue
            if up:
                self.peer = addr
                if len(data) > 9 and data[0] == 0xFD and int.from_bytes(data[7:10], "little") == 23:
                    self.sets += 1
            if self.sets > self.after:
                continue
            try:
                self.far.sendto(data, self.far_addr) if up else (self.peer and self.near.sendto(data, self.peer))
            except OSError:
                pass

    def close(self):
        self.stop.set()
        for t in self.threads:
            t.join(2)
        self.near.close()
        self.far.close()


def test_outage_mid_upload_then_rerun_finishes(rig, tmp_path, capsys):
    f = _copy(px4_params.firmware_params_path(1), tmp_path / "module1.params")
    relay = BlackoutRelay(int(rig.conns[0].rsplit(":", 1)[1]), after=15)
    try:
        rc = famdq(["params", "upload", "--retries", "1", "--link-timeout", "1",
                    "--connect", f"udpout:127.0.0.1:{relay.port}", "--file", str(f)])
        err = capsys.readouterr().err
        assert rc == 1 and "rerun the same command to finish" in err
    finally:
        relay.close()
    want = px4_params.module_values(1)
    names = [e.name for e in read_params_file(f).entries]
    done = [n for n in names if rig.value(0, n) == want[n]]
    assert len(done) < len(names)
    (backup,) = tmp_path.glob("module1.params.backup-1-*.params")
    assert {e.name: e.value for e in read_params_file(backup).entries}["MAV_TYPE"] == 0     # intact: values before
    assert famdq(["params", "upload", "--connect", rig.conns[0], "--file", str(f)]) == 0
    assert all(rig.value(0, n) == want[n] for n in names)


class FakeArduPilot:
    """A minimal ArduPilot-like parameter server on loopback UDP: HEARTBEAT autopilot 3 and
    C-cast integer parameters (the float *value*, not its bits)."""

    def __init__(self, params):
        from famdq_link.mavlink import local_port, open_connection
        self.link = open_connection("udpin:127.0.0.1:0", source_system=1, source_component=1)
        self.conn = f"udpout:127.0.0.1:{local_port(self.link)}"
        self.params = dict(params)                 # name → [value, MAV_PARAM_TYPE code]
        self.wire_seen = {}
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _send(self, name):
        names = list(self.params)
        value, code = self.params[name]
        self.link.mav.param_value_send(name.encode(), float(value), code, len(names), names.index(name))

    def _run(self):
        import time
        last_hb = 0.0
        while not self.stop.is_set():
            if time.monotonic() - last_hb > 0.2 and self.link.mav is not None:
                try:
                    self.link.mav.heartbeat_send(2, 3, 0, 0, 4)
                except OSError:
                    pass                        # nobody has spoken to us yet
                last_hb = time.monotonic()
            msg = self.link.recv_match(blocking=True, timeout=0.02)
            if msg is None:
                continue
            t = msg.get_type()
            if t == "PARAM_REQUEST_LIST":
                for name in list(self.params):
                    self._send(name)
            elif t == "PARAM_REQUEST_READ":
                names = list(self.params)
                name = msg.param_id if msg.param_index < 0 else names[msg.param_index]
                self._send(name)
            elif t == "PARAM_SET" and msg.param_id in self.params:
                self.wire_seen[msg.param_id] = msg.param_value
                code = self.params[msg.param_id][1]
                self.params[msg.param_id][0] = msg.param_value if code == 9 else int(round(msg.param_value))
                self._send(msg.param_id)

    def close(self):
        self.stop.set()
        self.thread.join(2)
        self.link.close()


def test_ardupilot_gets_c_cast_integers_and_no_px4_ranges(tmp_path, capsys):
    ap = FakeArduPilot({"ANGLE_MAX": [3000, 4], "BIG_INT": [100000, 6], "ATC_ANG_RLL_P": [4.5, 9], "MC_ROLL_P": [1.0, 9]})
    try:
        f = tmp_path / "ap.params"
        f.write_text("1\t1\tANGLE_MAX\t4500\t4\n1\t1\tBIG_INT\t123456\t6\n1\t1\tATC_ANG_RLL_P\t6.0\t9\n"
                     "1\t1\tMC_ROLL_P\t60.0\t9\n")         # PX4's range (≤ 12) is not ArduPilot's business
        backup = tmp_path / "mine.params"
        assert famdq(["params", "upload", "--backup", str(backup), "--connect", ap.conn, "--file", str(f)]) == 0
        assert ap.wire_seen["ANGLE_MAX"] == 4500.0 and ap.wire_seen["BIG_INT"] == 123456.0   # C cast, not bits
        assert ap.params["ANGLE_MAX"][0] == 4500 and ap.params["BIG_INT"][0] == 123456
        assert ap.params["ATC_ANG_RLL_P"][0] == 6.0 and ap.params["MC_ROLL_P"][0] == 60.0
        assert {e.name: e.value for e in read_params_file(backup).entries}["ANGLE_MAX"] == 3000
        assert "4 changed" in capsys.readouterr().out
    finally:
        ap.close()


def test_progress_bar_draws_on_a_terminal(monkeypatch):
    import io
    from famdq_tools.params_cmd import _progress_bar
    buf = io.StringIO()
    monkeypatch.setattr("sys.stderr", buf)
    assert _progress_bar("write 1", enabled=False) is None
    bar = _progress_bar("write 1", enabled=True)
    bar(15, 30, "MC_ROLL_P")
    bar(30, 30, "MC_YAW_P")
    text = buf.getvalue()
    assert "\rwrite 1 [###############...............] 15/30 MC_ROLL_P" in text
    assert "30/30" in text and text.endswith("\n")


def test_lossy_link_still_completes_with_every_value_confirmed(rig, tmp_path, capsys):
    from famdq_sitl.linkemu import LinkSpec, UdpLinkProxy
    f = _copy(px4_params.firmware_params_path(1), tmp_path / "module1.params")
    spec = LinkSpec(latency_s=0.003, jitter_s=0.002, loss=0.2)    # 20 % of datagrams lost each way
    with UdpLinkProxy(("127.0.0.1", 0), ("127.0.0.1", int(rig.conns[0].rsplit(":", 1)[1])), spec, seed=3) as proxy:
        conn = f"udpout:127.0.0.1:{proxy.listen_address[1]}"
        assert famdq(["params", "upload", "--retries", "8", "--echo-timeout", "0.1", "--connect", conn,
                      "--file", str(f)]) == 0
        counters = proxy.counters()
    assert counters["up"]["dropped_loss"] > 0 and counters["down"]["dropped_loss"] > 0, counters
    want = px4_params.module_values(1)
    assert all(rig.value(0, e.name) == want[e.name] for e in read_params_file(f).entries)
    assert "0 failed" in capsys.readouterr().out


def test_upload_over_a_serial_radio_stand_in(tmp_path, capsys):
    """Two joined pseudo-terminals stand in for the module's radio (a serial device path)."""
    ptylink = pytest.importorskip("famdq_sitl.ptylink")
    from famdq_sitl.fc_runner import FCRunner
    from famdq_sitl.module_fc import ModuleFC
    boot = tmp_path / "defaults.params"
    boot.write_text("# PX4 defaults only\n")
    with ptylink.PtyPair() as radio:
        fc = ModuleFC(2, VEH, radio.device_a, WallClock(), params_path=boot)
        with FCRunner([fc]) as runner:
            f = _copy(px4_params.firmware_params_path(2), tmp_path / "module2.params")
            assert famdq(["params", "upload", "--connect", f"{radio.device_b},921600", "--file", str(f)]) == 0
            want = px4_params.module_values(2)
            assert all(runner.call(lambda n=e.name: fc.params[n]) == want[e.name] for e in read_params_file(f).entries)
            assert not runner.errors
    assert "0 failed" in capsys.readouterr().out
