"""MAVLink 2 signing pieces (onboard.links.mavlink.signing): key files, MAVProxy's passphrase
derivation, the secret-keeping SigningKey, SignedMAVLink's checks and the persisted state."""

from __future__ import annotations

import copy
import hashlib
import json
import os
import pickle

import pytest
from pymavlink.dialects.v20 import common as M

from onboard.links.mavlink.signing import (CRASH_MARGIN, FUTURE_TOLERANCE, SignedMAVLink, SigningError,
                                           SigningKey, SigningState, VehicleSigning, key_from_passphrase,
                                           load_key_file, signing_timestamp, write_key_file)

KEY = SigningKey(bytes(range(1, 33)))
OTHER = SigningKey(bytes(range(101, 133)))


def signer(key: SigningKey | None, sysid=255, compid=190, link_id=0, timestamp=None) -> M.MAVLink:
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing = key.secret(), True
        mav.signing.link_id = link_id
        mav.signing.timestamp = signing_timestamp() if timestamp is None else timestamp
    return mav


def receiver(key: SigningKey = KEY, streams=None) -> SignedMAVLink:
    mav = SignedMAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    mav.signing.secret_key = key.secret()
    mav.signing.allow_unsigned_callback = lambda m, msg_id: msg_id == M.MAVLINK_MSG_ID_HEARTBEAT
    mav.signing.timestamp = signing_timestamp()
    if streams is not None:
        mav.signing.stream_timestamps = streams
    return mav


def ping(seq=0):
    return M.MAVLink_ping_message(1, seq, 0, 0)


def accepted(rx, wire) -> bool:
    msgs = rx.parse_buffer(wire) or []
    return len(msgs) == 1 and msgs[0].get_type() != "BAD_DATA"


# -------------------------------------------------------------------------------- key files

def test_key_file_round_trip_mode_0600(tmp_path):
    path = tmp_path / "k.key"
    write_key_file(path, KEY)
    assert os.stat(path).st_mode & 0o777 == 0o600
    assert path.read_text() == KEY.secret().hex() + "\n"
    assert load_key_file(path) == KEY
    with pytest.raises(SigningError, match="exists"):
        write_key_file(path, OTHER)
    os.chmod(path, 0o644)
    write_key_file(path, OTHER, overwrite=True)          # the old mode is not kept
    assert os.stat(path).st_mode & 0o777 == 0o600 and load_key_file(path) == OTHER


@pytest.mark.parametrize("content, why", [
    ("ab" * 31 + "\n", "64 hex"), ("zz" * 32 + "\n", "64 hex"), ("ab" * 32 + "\nab\n", "several lines"),
    ("", "64 hex"), ("ab" * 33, "64 hex"), (" " + "ab" * 32, "64 hex")])
def test_malformed_key_files_refused_without_showing_them(tmp_path, content, why):
    path = tmp_path / "bad.key"
    path.write_text(content)
    os.chmod(path, 0o600)
    with pytest.raises(SigningError, match=why) as e:
        load_key_file(path)
    assert str(path) in e.value.reason and (not content.strip() or content.strip()[:16] not in e.value.reason)


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o660, 0o666, 0o602])
def test_key_readable_by_others_refused(tmp_path, mode):
    path = tmp_path / "k.key"
    write_key_file(path, KEY)
    os.chmod(path, mode)
    with pytest.raises(SigningError, match=f"mode {mode:04o}.*chmod 600"):
        load_key_file(path)


def test_missing_and_directory_refused(tmp_path):
    with pytest.raises(SigningError, match="no such key file"):
        load_key_file(tmp_path / "nope")
    d = tmp_path / "dir"
    d.mkdir(mode=0o700)
    with pytest.raises(SigningError, match="not a regular file"):
        load_key_file(d)


def test_passphrase_is_mavproxys_derivation():
    from MAVProxy.modules.mavproxy_signing import SigningModule
    for phrase in ("hunter2", "Tandem-team-key-2026", "x"):
        ours = key_from_passphrase(phrase).secret()
        assert ours == SigningModule.passphrase_to_key(None, phrase)    # MAVProxy's own code
        assert ours == hashlib.sha256(phrase.encode()).digest()
    for bad in ("", "two words", "naïve"):
        with pytest.raises(SigningError):
            key_from_passphrase(bad)


def test_key_never_shows_itself():
    text = repr(KEY) + str(KEY) + f"{KEY}"
    raw = KEY.secret()
    assert raw.hex() not in text and raw.hex().upper() not in text and KEY.fingerprint in text
    with pytest.raises(TypeError):
        pickle.dumps(KEY)
    with pytest.raises(TypeError):
        copy.deepcopy(KEY)
    with pytest.raises(TypeError):
        json.dumps(KEY)
    with pytest.raises(AttributeError):
        KEY._key = b"x" * 32
    with pytest.raises(SigningError):
        SigningKey(b"short")


# ------------------------------------------------------------------------- SignedMAVLink

def test_good_signature_accepted_unsigned_wrong_key_and_tampered_refused():
    rx = receiver()
    assert accepted(rx, ping().pack(signer(KEY)))
    assert not accepted(rx, ping().pack(signer(None)))                   # unsigned
    assert not accepted(rx, ping().pack(signer(OTHER, link_id=3)))       # wrong key
    wire = bytearray(ping().pack(signer(KEY, link_id=4)))
    wire[-1] ^= 0xFF                                                     # tampered signature
    assert not accepted(rx, bytes(wire))
    hb = M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(signer(None))
    (m,) = rx.parse_buffer(hb)
    assert m.get_type() == "HEARTBEAT" and not m.get_signed()            # the documented exception


def test_replay_in_the_same_session_refused():
    rx = receiver()
    tx = signer(KEY)
    first, second = ping(1).pack(tx), ping(2).pack(tx)
    assert accepted(rx, first) and accepted(rx, second)
    assert not accepted(rx, first) and not accepted(rx, second)


def test_forged_far_future_packet_does_not_lock_the_sender_out():
    """pymavlink alone records the stream timestamp before it checks the signature."""
    rx = receiver()
    tx = signer(KEY)
    assert accepted(rx, ping(1).pack(tx))
    future = signing_timestamp() + 10 ** 9
    forged = signer(OTHER, timestamp=future)            # same stream (link 0, 255, 190), bad key
    assert not accepted(rx, ping(2).pack(forged))
    assert accepted(rx, ping(3).pack(tx))               # the genuine sender still gets through
    plain = M.MAVLink(None, 1, 1)
    plain.signing.secret_key = KEY.secret()
    plain.signing.timestamp = signing_timestamp()
    plain.robust_parsing = True
    assert not accepted(plain, ping(2).pack(forged))
    assert not accepted(plain, ping(4).pack(tx)), "pymavlink's own check is locked out (why the wrapper)"


def test_timestamps_more_than_a_minute_ahead_or_behind_refused():
    rx = receiver()
    now = signing_timestamp()
    assert not accepted(rx, ping().pack(signer(KEY, link_id=1, timestamp=now + FUTURE_TOLERANCE + 10 ** 5)))
    assert rx.rejected_future == 1
    assert accepted(rx, ping().pack(signer(KEY, link_id=2, timestamp=now + FUTURE_TOLERANCE - 10 ** 5)))
    rx2 = receiver()
    assert not accepted(rx2, ping().pack(signer(KEY, link_id=3, timestamp=now - 61 * 10 ** 5)))  # new stream, old
    assert accepted(rx2, ping().pack(signer(KEY, link_id=4, timestamp=now - 59 * 10 ** 5)))


# --------------------------------------------------------------------- persisted state

def test_state_survives_a_restart_and_refuses_the_old_packets(tmp_path):
    path = tmp_path / "v1.state"
    state = SigningState(path).load()
    assert state.loaded_clean is None and abs(state.timestamp - signing_timestamp()) < 10 ** 5
    rx = receiver(streams=state.streams)
    tx = signer(KEY)
    captured = [ping(i).pack(tx) for i in range(5)]
    assert all(accepted(rx, w) for w in captured)
    assert state.save(rx.signing.timestamp, clean=True, force=True)
    data = json.loads(path.read_text())
    assert data["clean"] is True and data["streams"][0][:3] == [0, 255, 190]
    assert KEY.secret().hex() not in path.read_text()
    # restart: a fresh receiver on the loaded state
    state2 = SigningState(path).load()
    assert state2.loaded_clean is True and state2.timestamp > data["timestamp"]
    rx2 = receiver(streams=state2.streams)
    rx2.signing.timestamp = state2.timestamp
    assert not any(accepted(rx2, w) for w in captured)
    assert accepted(rx2, ping(9).pack(tx))              # the sender goes on


def test_unclean_stop_raises_every_timestamp_by_the_margin(tmp_path):
    path = tmp_path / "v1.state"
    state = SigningState(path).load()
    state.streams[(0, 255, 190)] = 1000
    state.save(5000, force=True)                        # clean=False: as written in flight
    loaded = SigningState(path).load()
    assert loaded.loaded_clean is False
    assert loaded.streams[(0, 255, 190)] == 1000 + CRASH_MARGIN
    assert loaded.timestamp >= 5000 + CRASH_MARGIN


def test_state_writes_are_rate_limited_and_skipped_when_unchanged(tmp_path):
    t = [100.0]
    state = SigningState(tmp_path / "s", clock=lambda: t[0]).load()
    assert state.save(10, force=True)
    state.streams[(1, 2, 3)] = 7
    assert not state.save(10)                           # within the period
    t[0] += 1.5
    assert state.save(10)
    t[0] += 1.5
    assert not state.save(10)                           # nothing changed


@pytest.mark.parametrize("content", ["", "{}", "[1]", '{"version": 2}', "not json",
                                     '{"version":1,"timestamp":-1,"streams":[],"clean":true}',
                                     '{"version":1,"timestamp":1,"streams":[[999,1,1,1]],"clean":true}'])
def test_corrupt_state_file_refused(tmp_path, content):
    path = tmp_path / "s"
    path.write_text(content)
    with pytest.raises(SigningError, match="not a signing state file"):
        SigningState(path).load()


def test_vehicle_signing_from_files(tmp_path):
    write_key_file(tmp_path / "k", KEY)
    vs = VehicleSigning.from_files(tmp_path / "k", tmp_path / "k.vehicle1.state")
    kw = vs.endpoint_kwargs(accept_unsigned=True)
    assert kw["signing_key"] == KEY and kw["accept_unsigned"] and kw["signing_streams"] is vs.state.streams


# --------------------------------------------------------------------------- the CLIs

def test_cli_options_refuse_bad_keys_with_a_message(tmp_path, capsys):
    from onboard.cli import main as onboard_main
    from sim_vehicle.cli import main as sim_main
    key = tmp_path / "k"
    write_key_file(key, KEY)
    os.chmod(key, 0o640)
    base = ["--vehicle", "serial:/dev/null:57600", "--path", "path1", "--gains", "path1", "--mavlink", "udp:127.0.0.1:1"]
    assert onboard_main([*base, "--signing-key", str(key)]) == 2
    err = capsys.readouterr().err
    assert "mode 0640" in err and "Traceback" not in err and KEY.secret().hex() not in err
    assert sim_main(["run", "--signing-key", str(key)]) == 2
    err = capsys.readouterr().err
    assert "mode 0640" in err and KEY.secret().hex() not in err
    bad = tmp_path / "bad"
    bad.write_text("00" * 31 + "\n")
    os.chmod(bad, 0o600)
    assert onboard_main([*base, "--signing-key", str(bad)]) == 2
    assert "64 hex" in capsys.readouterr().err
    os.chmod(key, 0o600)
    for url in ("udp:10.1.2.3:14550", "udpin:0.0.0.0:14550"):
        with pytest.raises(SystemExit) as e:
            onboard_main([*base, "--signing-key", str(key), "--mavlink-unsigned", url])
        assert e.value.code == 2
        assert "only a serial link or a loopback UDP link" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        onboard_main([*base, "--mavlink-unsigned", "serial:/dev/ttyUSB0:57600"])
    assert "needs --signing-key" in capsys.readouterr().err
    assert sim_main(["run", "--unsigned-api"]) == 2


def test_gcs_keygen_and_bad_key(tmp_path, capsys, monkeypatch):
    import io
    from gcs.cli import main as gcs_main
    path = tmp_path / "team.key"
    monkeypatch.setattr("sys.stdin", io.StringIO("lab-pass\n"))
    assert gcs_main(["signing", "keygen", str(path), "--passphrase"]) == 0
    out = capsys.readouterr().out
    assert load_key_file(path) == key_from_passphrase("lab-pass")
    assert key_from_passphrase("lab-pass").secret().hex() not in out and key_from_passphrase("lab-pass").fingerprint in out
    assert gcs_main(["signing", "keygen", str(path)]) == 2            # exists
    assert "exists" in capsys.readouterr().err
    assert gcs_main(["signing", "keygen", str(path), "--force"]) == 0
    assert load_key_file(path) != key_from_passphrase("lab-pass")
    os.chmod(path, 0o604)
    assert gcs_main(["--signing-key", str(path), "status"]) == 2
    err = capsys.readouterr().err
    assert "mode 0604" in err and "Traceback" not in err


def test_unwritable_state_path_refused_at_start(tmp_path):
    write_key_file(tmp_path / "k", KEY)
    with pytest.raises(SigningError, match="cannot write the signing state"):
        VehicleSigning.from_files(tmp_path / "k", tmp_path / "no-such-dir" / "s.state")


def test_setup_signing_replaces_the_key_on_every_link_and_in_the_file(tmp_path):
    from tests.support.inprocess_autopilot import InjectedEndpoint
    write_key_file(tmp_path / "k", KEY)
    vs = VehicleSigning.from_files(tmp_path / "k", tmp_path / "k.state")
    eps = [InjectedEndpoint(f"inproc:{i}", i, sysid=1, **vs.endpoint_kwargs()) for i in range(2)]
    assert vs.replace_key(eps, None, 0) is not None                    # no disabling
    assert vs.replace_key(eps, OTHER, signing_timestamp()) is None
    assert load_key_file(tmp_path / "k") == OTHER and os.stat(tmp_path / "k").st_mode & 0o777 == 0o600
    for ep in eps:
        ep.inject(ping().pack(signer(KEY, link_id=7)))
        ep.inject(ping().pack(signer(OTHER, link_id=8)))
        assert [m.get_type() for m in ep.read()] == ["PING"] and ep.stats["rx_rejected"] == 1
        ep.send(ping())
        assert accepted(receiver(OTHER), ep.sent[-1]) and not accepted(receiver(KEY), ep.sent[-1])


def test_gcs_relays_only_signed_messages_when_it_has_a_key():
    from gcs.team import Team

    class Vehicle:
        sysid, route = 2, None                 # no route: forward would raise if it tried
    team = Team(["udpin:127.0.0.1:0"], signing_key=KEY)
    unsigned = M.MAVLink(None, 1, 1).parse_buffer(ping().pack(signer(None, sysid=1, compid=1)))[0]
    team.forward(unsigned, Vehicle())          # dropped, not sent
    from gcs.errors import GcsError
    signed = receiver().parse_buffer(ping().pack(signer(KEY, sysid=1, compid=1)))[0]
    assert signed.get_signed()
    with pytest.raises(GcsError, match="no route"):
        team.forward(signed, Vehicle())
