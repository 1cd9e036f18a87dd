"""MAVLink 2 signing end to end with real clients against a signed `sim_vehicle run`
(docs/signing.md).

One vehicle started with `--signing-key KEY --unsigned-api`: its ground-station link is
signed-only, its API link (MAVSDK's) is the documented local exception that also accepts
unsigned messages. The key file is made by `gcs signing keygen --passphrase` so that
MAVProxy's `signing key PASSPHRASE` is the same key.

* pymavlink with `setup_signing` and the right key arms, takes off and lands it over the
  signed link; with a wrong key, or none, nothing it sends is taken — it sees the refusal
  STATUSTEXT and the SIGN_REJ counter grow;
* MAVProxy with `signing key` arms, takes off and lands it; with a wrong passphrase it cannot
  arm it;
* MAVSDK (cannot sign) sees the refusal on the signed link (its arm times out, the STATUSTEXT
  says why) and flies over the unsigned local link;
* `gcs status` shows how the vehicle signs and its SIGN_REJ count;
* signed commands captured from a session are refused when sent again, in the session and
  after the vehicle restarts (a second `sim_vehicle run` on the same key and state);
* the key's bytes and hex are in no output of these signed flights (logs, CSVs, summaries,
  the state file, MAVProxy's and `gcs log record`'s tlogs).
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")      # pymavlink signs MAVLink 2 only

import asyncio  # noqa: E402
import hashlib  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from tests.interop.test_mavproxy import _children, _mavproxy, _stop_mavproxy  # noqa: E402
from tests.support.sitl_run import SLOW_ARMING, SPEEDUP_4X, start_sitl, stop_sitl  # noqa: E402

pytestmark = pytest.mark.processes

PASSPHRASE = "tandem-lab-key-15"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()      # MAVProxy's derivation
ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED


def _gcs(*args, stdin: str | None = None, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs.cli", *args], input=stdin, capture_output=True,
                          text=True, timeout=timeout_s)


@pytest.fixture(scope="module")
def keyfile(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("key") / "team.key"
    r = _gcs("signing", "keygen", str(path), "--passphrase", stdin=PASSPHRASE + "\n")
    assert r.returncode == 0, r.stderr
    assert KEY.hex() not in r.stdout + r.stderr
    assert path.read_text().strip() == KEY.hex() and path.stat().st_mode & 0o777 == 0o600
    return path


@pytest.fixture(scope="module")
def signed(tmp_path_factory, keyfile):
    s = start_sitl(tmp_path_factory.mktemp("signed"), 1, "--signing-key", str(keyfile), "--unsigned-api", *SPEEDUP_4X,
                   *SLOW_ARMING)      # MAVProxy: arm and take-off are two typed commands (and an ACK) apart
    try:
        yield s
    finally:
        stop_sitl(s)


def connect(port: int, key: bytes | None, link_id: int = 1, observe: bool = False):
    """pymavlink on `port`; with `key`, signing set up. `observe`: also take what it cannot verify."""
    c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190,
                                   dialect="common")
    if key is not None:
        c.setup_signing(key, sign_outgoing=True, link_id=link_id,
                        allow_unsigned_callback=(lambda mav, msg_id: True) if observe else None)
    hb = c.wait_heartbeat(timeout=10)
    assert hb is not None, f"no heartbeat on {port}"
    c.target_system, c.target_component = hb.get_srcSystem(), 1
    return c


def recv(c, types, timeout_s: float = 3.0, cond=None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = c.recv_match(type=types, blocking=True, timeout=min(0.5, max(0.01, deadline - time.monotonic())))
        if m is not None and m.get_srcSystem() == c.target_system and (cond is None or cond(m)):
            return m
    return None


def command(c, cmd: int, *params) -> bytes:
    """Pack (signed if the connection signs), send, and return the wire bytes (for replay)."""
    p = list(params) + [0.0] * (7 - len(params))
    msg = M.MAVLink_command_long_message(c.target_system, 1, cmd, 0, *p)
    wire = msg.pack(c.mav)
    c.mav.seq = (c.mav.seq + 1) % 256
    c.write(wire)
    return wire


def ack(c, cmd: int, timeout_s: float = 3.0):
    return recv(c, "COMMAND_ACK", timeout_s, lambda m: m.command == cmd)


def drain(c) -> None:
    while c.recv_match(blocking=False) is not None:
        pass


def sign_rej(c, timeout_s: float = 3.0) -> int | None:
    """The vehicle's SIGN_REJ counter as it is now (what queued meanwhile is dropped first)."""
    drain(c)
    m = recv(c, "NAMED_VALUE_INT", timeout_s, lambda m: m.name == "SIGN_REJ")
    return None if m is None else m.value


def heartbeat(c):
    c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)


def wait_armed(c, armed: bool, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        heartbeat(c)
        hb = recv(c, "HEARTBEAT", 1.5)
        if hb is not None and bool(hb.base_mode & ARMED) == armed:
            return True
    return False


def until_counted(c, n_target: int, timeout_s: float = 6.0) -> tuple[int | None, list, bool]:
    """Read what the vehicle sends until its SIGN_REJ reaches `n_target` and a HEARTBEAT came
    after that: by then it has handled every message it counted (an ACK of one it took would
    have come before), so there is no fixed window to wait out. (The last SIGN_REJ, the
    COMMAND_ACKs seen, whether any HEARTBEAT showed it armed.)"""
    n, acks, armed, counted = None, [], False, False
    deadline, next_hb = time.monotonic() + timeout_s, 0.0
    while time.monotonic() < deadline:
        if time.monotonic() >= next_hb:
            heartbeat(c)
            next_hb = time.monotonic() + 1.0
        m = c.recv_match(type=["NAMED_VALUE_INT", "COMMAND_ACK", "HEARTBEAT"], blocking=True, timeout=0.2)
        if m is None or m.get_srcSystem() != c.target_system:
            continue
        if m.get_type() == "COMMAND_ACK":
            acks.append(m)
        elif m.get_type() == "HEARTBEAT":
            armed |= bool(m.base_mode & ARMED)
            if counted:
                break
        elif m.name == "SIGN_REJ":
            n = m.value
            counted = n >= n_target
    return n, acks, armed


def fly(c, what: str) -> None:
    """Arm, take off to 1 m above home, land, disarmed: each step acknowledged."""
    home = recv(c, "HOME_POSITION", 5.0)
    assert home is not None, what
    command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    a = ack(c, M.MAV_CMD_COMPONENT_ARM_DISARM)
    assert a is not None and a.result == M.MAV_RESULT_ACCEPTED and a.get_signed(), (what, a)
    command(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, home.altitude * 1e-3 + 1.0)
    a = ack(c, M.MAV_CMD_NAV_TAKEOFF)
    assert a is not None and a.result == M.MAV_RESULT_ACCEPTED, (what, a)
    pos = None
    deadline = time.monotonic() + 25.0
    while time.monotonic() < deadline:
        heartbeat(c)
        pos = recv(c, "GLOBAL_POSITION_INT", 1.0)
        if pos is not None and abs(pos.relative_alt * 1e-3 - 1.0) < 0.15:
            break
    else:
        raise AssertionError(f"{what}: not at 1 m within 25 s ({pos})")
    command(c, M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    a = ack(c, M.MAV_CMD_NAV_LAND)
    assert a is not None and a.result == M.MAV_RESULT_ACCEPTED, (what, a)
    assert wait_armed(c, False, 30.0), f"{what}: not disarmed within 30 s of NAV_LAND"


# ---------------------------------------------------------------------------- pymavlink

def test_pymavlink_with_the_key_flies_the_signed_vehicle(signed):
    c = connect(signed.gcs_port, KEY, link_id=11)
    try:
        hb = recv(c, "HEARTBEAT", 3.0)
        assert hb is not None and hb.get_signed(), "the vehicle signs with the team key"
        fly(c, "pymavlink, right key")
    finally:
        c.close()


@pytest.mark.parametrize("key", [hashlib.sha256(b"not-the-team-key").digest(), None], ids=["wrong-key", "unsigned"])
def test_pymavlink_without_the_key_cannot_arm(signed, key):
    c = connect(signed.gcs_port, key, link_id=12, observe=True)
    try:
        n0 = sign_rej(c)
        assert n0 is not None
        seen = []
        for _ in range(5):
            command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            end = time.monotonic() + 0.6
            while time.monotonic() < end:
                m = recv(c, ["COMMAND_ACK", "STATUSTEXT"], 0.2)
                if m is not None:
                    seen.append(m)
        # the counter the vehicle reports: our 5 commands (+ whatever else we sent unsigned)
        n1, acks, armed = until_counted(c, n0 + 5)
        seen += acks
        assert not [m for m in seen if m.get_type() == "COMMAND_ACK"], seen      # not even an answer
        assert any("refused: signing required" in m.text for m in seen if m.get_type() == "STATUSTEXT"), seen
        assert not armed
        assert n1 is not None and n1 >= n0 + 5, (n0, n1)
    finally:
        c.close()


# ----------------------------------------------------------------------------- MAVProxy

def _run_mavproxy(work: Path, port: int, script: list[tuple[str, float, str | None]]) -> str:
    """MAVProxy on `port`, commands typed on its stdin; its console. After each command:
    with `until` text, wait until the console shows it (what the step was for: an ACK, a
    STATUSTEXT), at most `pause_s`; without, a fixed pause of `pause_s` (a wait for nothing
    to happen)."""
    work.mkdir(parents=True, exist_ok=True)
    out_path = work / "mavproxy.out"
    env = dict(os.environ, HOME=str(work), MAVLINK20="1")
    with open(out_path, "wb") as out:
        proc = subprocess.Popen([*_mavproxy(), f"--master=udpin:127.0.0.1:{port}", f"--state-basedir={work}",
                                 f"--logfile={work / 'mav.tlog'}", "--streamrate=4"],
                                stdin=subprocess.PIPE, stdout=out, stderr=subprocess.STDOUT, cwd=work, env=env)
    children: set[int] = set()
    try:
        deadline = time.monotonic() + 20.0
        while "online system" not in out_path.read_text(errors="replace") and time.monotonic() < deadline:
            time.sleep(0.2)
        for line, pause_s, until in script:
            seen = len(out_path.read_bytes())
            proc.stdin.write((line + "\n").encode())
            proc.stdin.flush()
            end = time.monotonic() + pause_s
            while time.monotonic() < end:
                children.update(_children(proc.pid))
                if until is not None and until in out_path.read_bytes()[seen:].decode(errors="replace"):
                    break
                time.sleep(0.1)
    finally:
        # an interactive MAVProxy waits in input() and ignores the SIGTERM's stop until a line
        # comes: end its input first, and it shuts down at once (else the whole grace)
        proc.stdin.close()
        _stop_mavproxy(proc, children, grace_s=5.0)
    return out_path.read_text(errors="replace")


def _flight_script(passphrase: str) -> list[tuple[str, float, str | None]]:
    # each step waits for its outcome (at most the old fixed pause of the 1x vehicle, or more)
    return [(f"signing key {passphrase}", 5.0, "Setup signing key"),
            ("arm throttle", 10.0, "COMPONENT_ARM_DISARM: ACCEPTED"),
            ("long MAV_CMD_NAV_TAKEOFF 0 0 0 nan nan nan 489.2", 20.0, "take-off complete"),     # home is 488 m AMSL
            ("long MAV_CMD_NAV_LAND 0 0 0 nan nan nan nan", 20.0, "landed: motors stopped")]


def test_mavproxy_with_the_passphrase_flies_it(signed, tmp_path):
    text = _run_mavproxy(tmp_path / "mp", signed.gcs_port, _flight_script(PASSPHRASE))
    assert "Setup signing key" in text, text
    assert "COMPONENT_ARM_DISARM: ACCEPTED" in text, text
    # 1.2 m above home is below MIS_TAKEOFF_ALT (1.5 m): PX4 takes off to the minimum and says so
    assert "NAV_TAKEOFF: ACCEPTED" in text and "Using minimum takeoff altitude" in text, text
    assert "take-off complete at 1.50 m" in text, text
    assert "NAV_LAND: ACCEPTED" in text and "landed: motors stopped" in text, text


def test_mavproxy_with_a_wrong_passphrase_cannot_arm(signed, tmp_path):
    obs = connect(signed.api_port, None)           # watches the API link, sends nothing
    try:
        n0 = sign_rej(obs)
        text = _run_mavproxy(tmp_path / "mp-wrong", signed.gcs_port,
                             [("signing key some-other-passphrase", 5.0, "Setup signing key"),
                              ("arm throttle", 3.0, None)])      # 3 s for an answer that must not come
        assert "Setup signing key" in text and "ARM_DISARM: ACCEPTED" not in text, text
        drain(obs)
        hb = recv(obs, "HEARTBEAT", 3.0)
        assert hb is not None and not hb.base_mode & ARMED
        n1 = sign_rej(obs)
        assert n1 > n0, (n0, n1)       # MAVProxy's arm, heartbeats aside, refused and counted
    finally:
        obs.close()


# ------------------------------------------------------------------------------- MAVSDK

def _mavsdk(port: int, body, timeout_s: float = 60.0):
    pytest.importorskip("mavsdk", minversion="4")
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async def main():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as mav:
            await asyncio.wait_for(mav.add_any_connection(f"udpin://0.0.0.0:{port}"), 5)
            system = await asyncio.wait_for(mav.first_autopilot(timeout_s=10.0), 12)
            assert system is not None
            tel, act = TelemetryAsync(system), ActionAsync(system)
            try:
                await body(tel, act)
            finally:
                tel.destroy()
                act.destroy()
    asyncio.run(asyncio.wait_for(main(), timeout_s))


def test_mavsdk_sees_the_refusal_on_the_signed_link(signed):
    from mavsdk.asyncio.plugins.action import ActionError

    async def body(tel, act):
        assert not await asyncio.wait_for(tel.armed(), 5)
        with pytest.raises(ActionError) as e:
            await asyncio.wait_for(act.arm(), 20)
        assert "TIMEOUT" in repr(e.value), e.value           # no answer to an unsigned command
        # the refusal STATUSTEXT (rate-limited to one per 5 s: ask again until the latest text
        # MAVSDK holds is one, in case a start-up text of the vehicle came after it)
        deadline = time.monotonic() + 15.0
        while True:
            st = await asyncio.wait_for(tel.status_text(), 5)
            if "refused: signing required" in st.text or time.monotonic() > deadline:
                break
            with pytest.raises(ActionError):
                await asyncio.wait_for(act.arm(), 20)
        assert "refused: signing required" in st.text, st.text
        assert not await asyncio.wait_for(tel.armed(), 5)
    _mavsdk(signed.gcs_port, body)


def test_mavsdk_flies_over_the_unsigned_local_link(signed):
    async def body(tel, act):
        await asyncio.wait_for(act.set_takeoff_altitude(1.0), 5)
        await asyncio.wait_for(act.arm(), 10)
        await asyncio.wait_for(act.takeoff(), 10)
        deadline = time.monotonic() + 25
        while time.monotonic() < deadline:
            pos = await asyncio.wait_for(tel.position(), 5)
            if abs(pos.relative_altitude_m - 1.0) < 0.15:
                break
            await asyncio.sleep(0.2)
        else:
            raise AssertionError("MAVSDK: not at 1 m within 25 s")
        await asyncio.wait_for(act.land(), 10)
        deadline = time.monotonic() + 30
        while await asyncio.wait_for(tel.armed(), 5):
            assert time.monotonic() < deadline, "not disarmed within 30 s of land"
            await asyncio.sleep(0.3)
    _mavsdk(signed.api_port, body, 90.0)


# --------------------------------------------------------------------------- gcs status

def test_gcs_status_shows_signing(signed, keyfile, tmp_path):
    url, sysid = signed.gcs_url, str(signed.sysid)        # named: no discovery settle window
    r = _gcs("--connect", url, "--sysid", sysid, "--signing-key", str(keyfile), "status")
    assert r.returncode == 0, r.stderr
    head, row = r.stdout.strip().splitlines()[:2]
    cols = dict(zip(head.split(), row.split()))
    assert cols["signed"] == "yes" and cols["sig_rej"].isdigit(), r.stdout
    r = _gcs("--connect", url, "--sysid", sysid, "status")
    head, row = r.stdout.strip().splitlines()[:2]
    assert dict(zip(head.split(), row.split()))["signed"] == "nokey", r.stdout
    other = tmp_path / "other.key"
    assert _gcs("signing", "keygen", str(other)).returncode == 0
    r = _gcs("--connect", url, "--sysid", sysid, "--signing-key", str(other), "status")
    head, row = r.stdout.strip().splitlines()[:2]
    assert dict(zip(head.split(), row.split()))["signed"] == "wrongkey", r.stdout
    # a key file other users can read is refused before anything is sent
    os.chmod(other, 0o644)
    r = _gcs("--connect", url, "--signing-key", str(other), "arm")
    assert r.returncode == 2 and "mode 0644" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_gcs_signed_commands_and_tlog(signed, keyfile, tmp_path):
    """`gcs --signing-key` arms and disarms it; `gcs log record` of the signed link meanwhile,
    ended by Ctrl-C (its normal end, exit 0) once the commands are done: it records just their
    span, where a fixed --duration-s would have to guess it (--duration-s: the unit tests)."""
    tlog = tmp_path / "gcs.tlog"
    rec = subprocess.Popen([sys.executable, "-m", "gcs.cli", "--connect", f"udpin:127.0.0.1:{signed.api_port}",
                            "--signing-key", str(keyfile), "log", "record", str(tlog), "--duration-s", "60"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    one = ("--connect", signed.gcs_url, "--sysid", str(signed.sysid))     # named: no discovery settle window
    try:
        r = _gcs(*one, "--signing-key", str(keyfile), "arm")
        assert r.returncode == 0 and "arm accepted" in r.stdout, r.stdout + r.stderr
        r = _gcs(*one, "--signing-key", str(keyfile), "disarm")
        assert r.returncode == 0, r.stdout + r.stderr
        r = _gcs(*one, "arm")
        assert r.returncode == 1, r.stdout + r.stderr          # unsigned: refused (no answer)
    finally:
        rec.send_signal(signal.SIGINT)
        out, err = rec.communicate(timeout=30)
    assert rec.returncode == 0 and tlog.stat().st_size > 0, err


# ------------------------------------------------------------------ replay and restart

def replay(c, wires: list[bytes], n_before: int) -> tuple[int | None, list, bool]:
    """Send `wires` again, byte for byte; then `until_counted` all of them."""
    addr = next(iter(c.clients))                              # the vehicle's address
    for w in wires:
        c.port.sendto(w, addr)
        time.sleep(0.05)
    return until_counted(c, n_before + len(wires))


def test_replay_refused_in_session_and_after_restart(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("replay")
    key = tmp / "replay.key"
    assert _gcs("signing", "keygen", str(key)).returncode == 0
    secret = bytes.fromhex(key.read_text())
    first = start_sitl(tmp / "first", 1, "--signing-key", str(key), *SPEEDUP_4X)
    try:
        c = connect(first.gcs_port, secret, link_id=21)
        assert recv(c, "HOME_POSITION", 10.0) is not None            # ready to arm
        captured = [command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)]
        assert ack(c, M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_ACCEPTED
        captured.append(command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 0))
        assert ack(c, M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_ACCEPTED
        msg = M.MAVLink_param_set_message(c.target_system, 1, b"MIS_TAKEOFF_ALT", 3.0, M.MAV_PARAM_TYPE_REAL32)
        wire = msg.pack(c.mav)
        c.write(wire)
        captured.append(wire)
        assert recv(c, "PARAM_VALUE", 3.0, lambda m: m.param_id == "MIS_TAKEOFF_ALT") is not None
        n0 = sign_rej(c)
        n1, acks, armed = replay(c, captured, n0)                 # the same session
        assert not acks and not armed, acks
        assert n1 - n0 == len(captured), (n0, n1)                 # 100 %, and nothing else
        c.close()
    finally:
        stop_sitl(first)
    state = Path(f"{key}.vehicle1.state")
    data = json.loads(state.read_text())
    assert data["clean"] is True and any(s[:3] == [21, 255, 190] for s in data["streams"]), data
    second = start_sitl(tmp / "second", 1, "--signing-key", str(key), *SPEEDUP_4X)
    try:
        obs = connect(second.gcs_port, secret, link_id=22)
        assert recv(obs, "HOME_POSITION", 10.0) is not None           # ready to arm: a replay would
        n, acks, armed = replay(obs, captured, 0)                 # after the restart
        assert not acks and not armed, acks
        assert n == len(captured), n
        # the replayed PARAM_SET of 3.0 did nothing: the new process has the default again
        obs.mav.param_request_read_send(obs.target_system, 1, b"MIS_TAKEOFF_ALT", -1)
        pv = recv(obs, "PARAM_VALUE", 3.0, lambda m: m.param_id == "MIS_TAKEOFF_ALT")
        assert pv is not None and abs(pv.param_value - 3.0) > 1e-3
        # a signed ground station with a fresh clock still commands it
        command(obs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack(obs, M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_ACCEPTED
        command(obs, M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        obs.close()
    finally:
        stop_sitl(second)
    _assert_no_key_in(tmp, secret, skip={key})


# ------------------------------------------------------------------------ keys are secret

def _assert_no_key_in(root: Path, secret: bytes, skip=frozenset()) -> int:
    needles = [secret, secret.hex().encode(), secret.hex().upper().encode()]
    files = [p for p in root.rglob("*") if p.is_file() and p not in skip]
    for p in files:
        data = p.read_bytes()
        for n in needles:
            assert n not in data, f"the key is in {p}"
    return len(files)


def test_the_key_is_in_no_output_of_the_signed_flights(signed, keyfile, tmp_path_factory):
    """Runs last in this module: everything the flights above wrote (the SITL's logs, CSVs and
    summaries, the signing state, MAVProxy's console and tlog, `gcs log record`'s tlog)."""
    base = Path(tmp_path_factory.getbasetemp())
    stop_sitl(signed)                        # summaries are written at the stop
    summary = json.loads((signed.work / "onboard1.json").read_text())
    sig = summary["mavlink"]["signing"]
    assert sig["rejected"] > 0 and "key_fingerprint" in sig
    n = _assert_no_key_in(base, KEY, skip={keyfile})
    kinds = {p.suffix for p in base.rglob("*") if p.is_file()}
    assert {".log", ".csv", ".json", ".tlog", ".state"} <= kinds, kinds
    assert n >= 8


# ------------------------------------------- forged messages over real sockets, a signed team

def _forged_wires(sysid: int, n: int, rng) -> list[bytes]:
    """`n` unsigned / wrongly signed / tampered messages of the kinds that command a vehicle."""
    from tests.unit.test_autopilot_signing import odometry
    unsigned = M.MAVLink(None, 255, 190)
    wrong = M.MAVLink(None, 255, 190)
    wrong.signing.secret_key, wrong.signing.sign_outgoing = hashlib.sha256(b"x").digest(), True
    wrong.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    right = M.MAVLink(None, 255, 190)
    right.signing.secret_key, right.signing.sign_outgoing, right.signing.link_id = KEY, True, 99
    right.signing.timestamp = wrong.signing.timestamp
    nan = math.nan
    kinds = [
        lambda: M.MAVLink_command_long_message(sysid, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0),
        lambda: M.MAVLink_command_long_message(sysid, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, nan, nan, nan, nan),
        lambda: M.MAVLink_set_mode_message(sysid, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 2 << 16),
        lambda: M.MAVLink_param_set_message(sysid, 1, b"MIS_TAKEOFF_ALT", 4.0, M.MAV_PARAM_TYPE_REAL32),
        lambda: M.MAVLink_mission_count_message(sysid, 1, 3, 0),
        lambda: M.MAVLink_mission_clear_all_message(sysid, 1, 0),
        lambda: M.MAVLink_set_position_target_local_ned_message(0, sysid, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                                1, 1, -1, 0, 0, 0, 0, 0, 0, 0, 0),
        lambda: odometry(time.monotonic(), 2.0)]
    out = []
    for i in range(n):
        msg = kinds[i % len(kinds)]()
        v = i % 3
        if v == 0:
            out.append(msg.pack(unsigned))
        elif v == 1:
            out.append(msg.pack(wrong))
        else:
            w = bytearray(msg.pack(right))
            w[-1 - rng.randrange(6)] ^= 0x10
            out.append(bytes(w))
    return out


def test_a_signed_team_hears_itself_and_refuses_forgeries(tmp_path_factory, keyfile):
    """Two vehicles on the team radio: each accepts the other's signed ODOMETRY; 600 forged
    messages on each ground-station link and 300 on the team radio are all refused and counted,
    and change nothing (both stay disarmed with their parameters)."""
    import random
    rng = random.Random(15)
    # the wall clock's team radio: it forwards whatever reaches it, as a real radio channel does
    # (the lock-step radio carries only the fenced datagrams of the simulated vehicles)
    team = start_sitl(tmp_path_factory.mktemp("team"), 2, "--signing-key", str(keyfile), "--clock", "wall")
    n_gcs, n_team = 600, 300
    import socket as _socket
    try:
        # each vehicle's GCS link: raw datagrams on the ground-station port, sent back to the
        # address each vehicle sends from
        sock = _socket.socket(_socket.AF_INET, _socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", team.gcs_port))
        sock.settimeout(0.5)
        parser = M.MAVLink(None)
        parser.robust_parsing = True

        def heard(timeout_s: float):
            """(message, sender address) of what the vehicles send to the port, for timeout_s."""
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                try:
                    data, addr = sock.recvfrom(65535)
                except _socket.timeout:
                    continue
                for m in parser.parse_buffer(data) or []:
                    if m.get_type() != "BAD_DATA":
                        yield m, addr

        by_sys = {}
        for m, addr in heard(15.0):
            by_sys[m.get_srcSystem()] = addr
            if len(by_sys) == 2:
                break
        assert set(by_sys) == {1, 2}, by_sys
        for sysid, addr in by_sys.items():
            for w in _forged_wires(sysid, n_gcs, rng):
                sock.sendto(w, addr)
                time.sleep(0.0005)
        # the team radio: forgeries sent to the hub are forwarded to both vehicles
        hub_port = int(next(line for line in team.stderr().splitlines() if "team radio" in line)
                       .rsplit(":", 1)[1].split()[0])
        forger = _socket.socket(_socket.AF_INET, _socket.SOCK_DGRAM)
        for w in _forged_wires(2, n_team, rng):
            forger.sendto(w, ("127.0.0.1", hub_port))
            time.sleep(0.001)
        forger.close()
        # until each vehicle's SIGN_REJ counts every forgery sent to it (what the summaries
        # are then checked for), instead of a fixed wait
        rej = {sysid: 0 for sysid in by_sys}
        for m, _ in heard(10.0):
            if m.get_type() == "NAMED_VALUE_INT" and m.name == "SIGN_REJ" and m.get_srcSystem() in rej:
                rej[m.get_srcSystem()] = m.value
                if min(rej.values()) >= n_gcs + n_team:
                    break
        sock.close()
    finally:
        stop_sitl(team)
    for sysid in (1, 2):
        summary = json.loads((team.work / f"onboard{sysid}.json").read_text())
        links = summary["mavlink"]["links"]
        gcs_link = next(v for v in links.values() if f":{team.gcs_port}/" in v["url"])
        team_link = links[str(len(links) - 1)]
        assert gcs_link["rx_rejected"] == n_gcs, gcs_link
        assert team_link["rx_rejected"] == n_team and team_link["signed"], team_link
        assert team_link["rx_packets"] > 50, team_link          # the teammate's signed ODOMETRY
        assert summary["mavlink"]["signing"]["rejected"] == n_gcs + n_team
        assert summary["mode"] in ("on_ground", "waiting"), summary["mode"]
        assert not any("armed" in e["text"] for e in summary["events"]), summary["events"]
