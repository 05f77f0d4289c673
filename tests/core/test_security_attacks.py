"""Attacker suite at the authenticator: every forgery of a signed command is refused with its reason,
counted, and never pushes a valid command out; valid commands keep being accepted."""

from __future__ import annotations

import math

import msgspec
import pytest

from bus.inprocess import InProcessBus
from fsw.messages import Header
from fsw.msgs.core import Command
from fsw.security import (
    AdmissionPolicy,
    CommandAuthenticator,
    CommandGate,
    CommandSigner,
    Envelope,
    KeyRing,
    RefusalReason,
    parse_envelope,
    sign_command,
)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(100, 132))
ROVER = "rover_a"
NOW = 5_000_000_000
EXPIRES = NOW + 30_000_000_000


def authenticator(tmp_path, **policy: int) -> CommandAuthenticator:
    ring = KeyRing(keys={"ground1": KEY, "ground2": OTHER_KEY}, revoked=frozenset({"fired"}))
    return CommandAuthenticator(ring, rover_id=ROVER, state_path=tmp_path / "state.json",
                                policy=AdmissionPolicy(**policy))


def valid(seq: int = 1, *, opcode: str = "guidance.RESUME", args: dict | None = None, session: str = "ground1",
          key: bytes = KEY, rover: str = ROVER, expires: int = EXPIRES) -> Command:
    return sign_command(key, session, rover, opcode, args if args is not None else {"speed": 0.5}, seq, expires)


def with_envelope(cmd: Command, **changes: object) -> Command:
    env = msgspec.structs.replace(parse_envelope(cmd.nonce), **changes)
    return msgspec.structs.replace(cmd, nonce=env.encode())


def test_two_valid_commands_in_a_row_are_both_accepted_and_attributed(tmp_path):
    auth = authenticator(tmp_path)
    first, second = auth.admit(valid(1), NOW), auth.admit(valid(2, opcode="fsw.NOOP", args={}), NOW)
    assert first.accepted and second.accepted, (first, second)
    assert (first.session, first.seq, second.session, second.seq) == ("ground1", 1, "ground1", 2)
    assert first.key_fingerprint and first.reason == ""
    third = auth.admit(valid(1, session="ground2", key=OTHER_KEY), NOW)
    assert third.accepted and third.session == "ground2"
    assert auth.stats().admitted_by_session == {"ground1": 2, "ground2": 1}


def test_a_gap_in_sequence_numbers_is_accepted_but_going_back_is_not(tmp_path):
    auth = authenticator(tmp_path)
    assert auth.admit(valid(10), NOW).accepted
    assert auth.admit(valid(9), NOW).reason == RefusalReason.REPLAYED
    assert auth.admit(valid(10), NOW).reason == RefusalReason.REPLAYED
    assert auth.admit(valid(11), NOW).accepted


FORGERIES = {
    "opcode": lambda c: msgspec.structs.replace(c, opcode="fdir.DISABLE"),
    "args": lambda c: msgspec.structs.replace(c, args={"speed": 5.0}),
    "args_key": lambda c: msgspec.structs.replace(c, args={"speed": 0.5, "extra": 1}),
    "args_type": lambda c: msgspec.structs.replace(c, args={"speed": "0.5"}),
    "session": lambda c: msgspec.structs.replace(c, session="ground2"),
    "cmd_seq": lambda c: msgspec.structs.replace(c, cmd_seq=c.cmd_seq + 1),
    "header_seq": lambda c: msgspec.structs.replace(c, header=msgspec.structs.replace(c.header, seq=99)),
    "header_stamp": lambda c: msgspec.structs.replace(c, header=msgspec.structs.replace(c.header, stamp_ns=1)),
    "header_source": lambda c: msgspec.structs.replace(c, header=msgspec.structs.replace(c.header, source="x")),
    "sequence": lambda c: with_envelope(c, seq=parse_envelope(c.nonce).seq + 1),
    "expiry": lambda c: with_envelope(c, expires_ns=parse_envelope(c.nonce).expires_ns + 1),
    "signature": lambda c: msgspec.structs.replace(c, signature=("0" if c.signature[0] != "0" else "1")
                                                   + c.signature[1:]),
}


@pytest.mark.parametrize("field", sorted(FORGERIES))
def test_forging_any_field_is_refused_as_bad_signature_and_the_genuine_one_still_runs(tmp_path, field):
    auth = authenticator(tmp_path)
    genuine = valid(1)
    admission = auth.admit(FORGERIES[field](genuine), NOW)
    assert not admission.accepted and admission.reason == RefusalReason.BAD_SIGNATURE, admission
    assert auth.admit(genuine, NOW).accepted
    assert auth.stats().refused_by_reason == {"bad_signature": 1}


def test_forged_rover_id_is_refused(tmp_path):
    auth = authenticator(tmp_path)
    for_other = valid(1, rover="rover_b")
    assert auth.admit(for_other, NOW).reason == RefusalReason.WRONG_ROVER
    relabelled = with_envelope(for_other, rover=ROVER)
    assert auth.admit(relabelled, NOW).reason == RefusalReason.BAD_SIGNATURE


def test_expired_and_too_distant_expiries_are_refused_in_rover_time(tmp_path):
    auth = authenticator(tmp_path, max_lifetime_ns=60_000_000_000)
    assert auth.admit(valid(1, expires=NOW - 1), NOW).reason == RefusalReason.EXPIRED
    assert auth.admit(valid(2, expires=NOW + 61_000_000_000), NOW).reason == RefusalReason.EXPIRY_TOO_FAR
    assert auth.admit(valid(3, expires=NOW), NOW).accepted
    late = valid(4, expires=NOW + 1_000)
    assert auth.admit(late, NOW + 1_001).reason == RefusalReason.EXPIRED


def test_unknown_revoked_unsigned_malformed_and_oversized_commands_are_refused_with_their_reason(tmp_path):
    auth = authenticator(tmp_path)
    good = valid(1)
    cases = {
        RefusalReason.UNKNOWN_SESSION: valid(1, session="mallory", key=bytes(32)),
        RefusalReason.REVOKED: valid(1, session="fired", key=KEY),
        RefusalReason.UNSIGNED: msgspec.structs.replace(good, signature=""),
        RefusalReason.BAD_LENGTH: msgspec.structs.replace(good, signature=good.signature + "00"),
        RefusalReason.MALFORMED: msgspec.structs.replace(good, nonce="1"),
    }
    for reason, cmd in cases.items():
        admission = auth.admit(cmd, NOW)
        assert (admission.accepted, admission.reason) == (False, reason), (reason, admission)
    assert auth.admit(msgspec.structs.replace(good, opcode="x" * 200), NOW).reason == RefusalReason.BAD_LENGTH
    huge = valid(2, args={"blob": "a" * 20_000})
    assert auth.admit(huge, NOW).reason == RefusalReason.BAD_LENGTH
    assert auth.admit(good, NOW).accepted
    assert auth.stats().refused == len(cases) + 2


@pytest.mark.parametrize("nonce", ["v1:rover_a:01:5", "v1:rover_a:0:5", "v1:rover_a:-1:5", "v2:rover_a:1:5",
                                   "v1:rover a:1:5", "v1:rover_a:1", "v1:rover_a:1:5:6", "v1:rover_a:1:+5",
                                   "v1:rover_a:1:99999999999999999999", "v1:rover_a:１:5"])
def test_non_canonical_envelopes_are_refused(nonce):
    with pytest.raises(ValueError, match=r"envelope|nonce"):
        parse_envelope(nonce)


def test_arguments_without_a_canonical_encoding_are_refused_as_malformed(tmp_path):
    auth = authenticator(tmp_path)
    good = valid(1)
    for args in ({"x": math.nan}, {"x": math.inf}, {"x": {1: 2}}, {"x": 1 << 70}, {"x": b"raw"}):
        cmd = msgspec.structs.replace(good, args=args)
        assert auth.admit(cmd, NOW).reason == RefusalReason.MALFORMED, args
    with pytest.raises(ValueError, match="canonical"):
        valid(2, args={"x": math.nan})


def test_a_flood_of_1000_forgeries_in_one_cycle_does_not_push_out_the_valid_command(tmp_path):
    auth = authenticator(tmp_path)
    gate = CommandGate(auth, now_ns=lambda: NOW, depth=64)
    genuine = valid(7)
    forgeries = []
    for i in range(1000):
        kind = i % 4
        if kind == 0:
            forgeries.append(msgspec.structs.replace(genuine, args={"speed": float(i)}))
        elif kind == 1:
            forgeries.append(valid(8 + i, session="mallory", key=bytes(32)))
        elif kind == 2:
            forgeries.append(valid(8 + i, key=bytes(32)))
        else:
            forgeries.append(with_envelope(genuine, seq=8 + i))
    gate.offer_all(forgeries[:500])
    gate.offer(genuine)
    gate.offer_all(forgeries[500:])
    admitted, refused = gate.take()
    assert [c for c, _ in admitted] == [genuine] and admitted[0][1].session == "ground1"
    stats = auth.stats()
    assert stats.admitted == 1 and stats.refused == 1000
    # altered copies of the genuine command that arrive after it are refused as replays, before any HMAC
    assert stats.refused_by_reason == {"bad_signature": 625, "replayed": 125, "unknown_session": 250}
    assert len(refused) == 64 and stats.responses_suppressed == 1000 - 64
    assert stats.events_suppressed == 1000 - 3 * 5
    assert all(not a.accepted for _, a in refused)
    assert sum(a.log_event for _, a in refused) == 10  # 5 per reason among the first 64 (two reasons)


def test_the_rate_limit_is_per_session_and_counts_only_authenticated_commands(tmp_path):
    auth = authenticator(tmp_path, max_per_window=3, window_ns=100_000_000)
    for i in range(50):
        assert auth.admit(valid(100 + i, key=bytes(32)), NOW).reason == RefusalReason.BAD_SIGNATURE
    results = [auth.admit(valid(seq), NOW).reason for seq in range(1, 6)]
    assert results == ["", "", "", "rate_limited", "rate_limited"]
    assert auth.admit(valid(1, session="ground2", key=OTHER_KEY), NOW).accepted
    assert auth.admit(valid(6), NOW + 100_000_000).accepted


def test_a_full_queue_counts_dropped_commands(tmp_path):
    auth = authenticator(tmp_path)
    gate = CommandGate(auth, now_ns=lambda: NOW, depth=2)
    gate.offer_all([valid(seq) for seq in (1, 2, 3)])
    admitted, _ = gate.take()
    assert [a.seq for _, a in admitted] == [1, 2] and auth.stats().dropped == 1


def test_stats_as_telemetry_name_every_reason(tmp_path):
    auth = authenticator(tmp_path)
    auth.admit(valid(1, rover="elsewhere"), NOW)
    auth.admit(valid(1), NOW)
    channels = auth.stats().as_telemetry()
    assert channels["refused_wrong_rover"] == 1 and channels["admitted"] == 1 and channels["refused"] == 1
    assert {f"refused_{r.value}" for r in RefusalReason} <= set(channels)
    assert sum(v for k, v in channels.items() if k.startswith("refused_")) == channels["refused"]


def test_compatible_filter_call_reads_the_rover_clock(tmp_path):
    now = [NOW]
    auth = CommandAuthenticator({"ground1": KEY}, rover_id=ROVER, now_ns=lambda: now[0])
    signer = CommandSigner("ground1", KEY, rover_id=ROVER, lifetime_ns=1_000)
    cmd = signer.sign("fsw.NOOP", rover_time_ns=NOW)
    assert auth(cmd) == (True, "")
    later = signer.sign("fsw.NOOP", rover_time_ns=NOW)
    now[0] = NOW + 2_000
    ok, why = auth(later)
    assert not ok and why.startswith("expired:")
    with pytest.raises(TypeError, match="now_ns"):
        CommandAuthenticator({"ground1": KEY})(cmd)


def test_signing_refuses_bad_names_and_numbers():
    with pytest.raises(ValueError, match="session"):
        sign_command(KEY, "bad session", ROVER, "fsw.NOOP", {}, 1, EXPIRES)
    with pytest.raises(ValueError, match="rover id"):
        sign_command(KEY, "ground1", "a:b", "fsw.NOOP", {}, 1, EXPIRES)
    with pytest.raises(ValueError, match="sequence number"):
        sign_command(KEY, "ground1", ROVER, "fsw.NOOP", {}, 0, EXPIRES)
    cmd = sign_command(KEY, "ground1", ROVER, "fsw.NOOP", None, 3, EXPIRES, cmd_seq=40, stamp_ns=9)
    assert cmd.header == Header(seq=3, stamp_ns=9, source="ground1") and cmd.cmd_seq == 40
    assert parse_envelope(cmd.nonce) == Envelope(rover=ROVER, seq=3, expires_ns=EXPIRES)


def test_a_gate_tapped_on_the_bus_verifies_commands_as_they_are_published(tmp_path):
    bus = InProcessBus()
    auth = authenticator(tmp_path)
    gate = CommandGate(auth, now_ns=lambda: NOW, depth=64)
    bus.tap(gate.tap)
    genuine = valid(3)
    for i in range(1000):
        bus.publish("/cmd", msgspec.structs.replace(genuine, opcode=f"fdir.DISABLE{i}"))
    bus.publish("/cmd/response", genuine)
    bus.publish("/cmd", genuine)
    admitted, _ = gate.take()
    assert [c for c, _ in admitted] == [genuine]
    assert auth.stats().refused == 1000 and auth.stats().admitted == 1
