"""The monitor's receiver (can_bridge.receiver): state moves only on accepted frames; a
new counter sequence confirmed before it is trusted; the freshness epoch under the CRC;
two senders on one id; the SecOC profile (issue 15)."""

from __future__ import annotations

import logging

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from safeacc.can_bridge import Codec, FrameError, Reason, database, stamp
from safeacc.can_bridge.codec import crc
from safeacc.can_bridge.receiver import SYNC_PERIODS, Receiver
from safeacc.can_bridge.secoc import Authenticator, KeyFileError, load_key
from safeacc.can_bridge.timebase import epoch

SETTINGS = settings(derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow])
PERIOD = 0.1
CLOCK_ERROR = 0.0005
RESYNC = 0.3
KEY = bytes(range(16))
LEAD = {"Valid": 1, "Distance": 40.0, "RelativeSpeed": -1.0}
LEAD_ID = database().get_message_by_name("LeadObject").frame_id


def lead(tx: Codec, t: float, **signals: float) -> can.Message:
    """The LeadObject sampled at ``t`` [s] (the period's instant)."""
    return tx.encode("LeadObject", {**LEAD, **signals, "SampleTime": stamp(t)}, sampled=t)


def raw(t: float, counter: int, sample_time: float | None = None, **signals: float) -> can.Message:
    """A LeadObject with any counter and stamp and a CRC valid for the epoch of ``t``
    (cantools directly: values outside the DBC ranges are written too)."""
    m = database().get_message_by_name("LeadObject")
    stamp_ms = stamp(t) if sample_time is None else sample_time
    values = {"TrackId": 0, **LEAD, **signals, "SampleTime": stamp_ms, "CRC": 0, "Counter": counter}
    data = bytearray(m.encode(values, scaling=True, strict=False))
    data[0] = crc(data, 0x12, epoch(t))
    return can.Message(arbitration_id=m.frame_id, is_extended_id=False, data=bytes(data))


def reason(rx: Receiver, msg: can.Message, now: float) -> FrameError:
    with pytest.raises(FrameError) as info:
        rx.accept(msg, now)
    return info.value


def receiver(auth: Authenticator | None = None) -> Receiver:
    return Receiver(Codec(), CLOCK_ERROR, RESYNC, auth)


# ---------------------------------------------------------------------- no rejected frame moves it


def bad_frames(tx: Codec, t: float, last_counter: int) -> dict[Reason, can.Message]:
    """One frame per rejection reason the receiver can give a LeadObject, each with the
    genuine sender's *next* counter where it has one (the poisoning of issue 15)."""
    nxt = (last_counter + 1) % 16
    good = raw(t, nxt)
    flipped = bytearray(good.data)
    flipped[3] ^= 0x01
    return {
        Reason.CRC_MISMATCH: can.Message(arbitration_id=LEAD_ID, is_extended_id=False,
                                         data=bytes(flipped)),
        Reason.OUT_OF_RANGE: raw(t, nxt, Distance=300.0),
        Reason.WRONG_LENGTH: can.Message(arbitration_id=LEAD_ID, is_extended_id=False,
                                         data=good.data[:6]),
        Reason.MALFORMED: can.Message(arbitration_id=LEAD_ID, is_extended_id=True,
                                      data=good.data),
        Reason.UNKNOWN_ID: can.Message(arbitration_id=0x123, is_extended_id=False,
                                       data=good.data),
        Reason.COUNTER_REPEATED: raw(t, last_counter, Distance=12.0),
        Reason.COUNTER_SKIPPED: raw(t, (last_counter + 8) % 16, Distance=12.0),
        Reason.NOT_FRESH: raw(t, nxt, sample_time=stamp(t - 0.2), Distance=12.0),
        Reason.FROM_FUTURE: raw(t, nxt, sample_time=stamp(t + 0.05), Distance=12.0),
    }  # fmt: skip


@pytest.mark.parametrize("why", [r for r in Reason if r not in (
    Reason.NOT_FINITE,  # no float signal in the DBC: no frame can carry a NaN
    Reason.AUTH_FAILED,  # the SecOC profile: test_secoc_refusals_change_nothing
    Reason.QUEUE_FULL,  # the monitor's queue, before the receiver (tests/monitor)
    Reason.UNCONFIRMED,  # only after a discontinuity: test_..._pending_sequence_...
)])  # fmt: skip
def test_a_rejected_frame_changes_nothing(why: Reason) -> None:
    """For every reason: the refused frame (the genuine next counter, or a repeated or
    skipped one, any stamp) leaves the counter, the freshness reference and the time of
    the last acceptance alone, and the genuine stream goes on as if it had not come."""
    tx, rx, twin = Codec(), receiver(), receiver()
    for k in range(40):
        t = 30.0 + k * PERIOD
        genuine = lead(tx, t)
        now = t + 0.03
        before = rx.reference("LeadObject")
        if before is not None:
            bad = bad_frames(tx, t, before[0])[why]
            assert reason(rx, bad, now).reason is why
            assert rx.reference("LeadObject") == before
        a, b = rx.accept(genuine, now), twin.accept(genuine, now)
        assert a == b and rx.reference("LeadObject") == twin.reference("LeadObject")


junk = st.builds(
    lambda counter, stamp_ms, distance, flip, length: (counter, stamp_ms, distance, flip, length),
    st.integers(0, 15),
    st.integers(0, 65535),
    st.sampled_from([5.0, 40.0, 300.0, 600.0]),
    st.one_of(st.none(), st.integers(0, 63)),
    st.sampled_from([8, 8, 8, 7]),
)


@SETTINGS
@given(st.lists(st.tuples(st.booleans(), junk), min_size=1, max_size=60))
def test_no_junk_frame_that_is_refused_changes_what_the_genuine_stream_gets(script) -> None:
    """Any counter, any stamp, any value, bit flips: every refused junk frame leaves the
    receiver exactly as a twin that never saw it, until a junk frame is *accepted* (then it
    was indistinguishable from a genuine one: a second sender, test_two_senders_...)."""
    tx, rx, twin = Codec(), receiver(), receiver()
    for k, (send_junk, (counter, stamp_ms, distance, flip, length)) in enumerate(script):
        t = 100.0 + k * PERIOD
        if send_junk:
            frame = raw(t, counter, sample_time=stamp_ms, Distance=distance)
            data = bytearray(frame.data)
            if flip is not None:
                data[flip // 8] ^= 1 << (flip % 8)
            frame = can.Message(arbitration_id=LEAD_ID, is_extended_id=False,
                                data=bytes(data[:length]))  # fmt: skip
            before = rx.reference("LeadObject")
            try:
                rx.accept(frame, t + 0.01)
            except FrameError:
                assert rx.reference("LeadObject") == before
            else:
                return
        genuine = lead(tx, t)
        outcomes = []
        for r in (rx, twin):
            try:
                outcomes.append(r.accept(genuine, t + 0.03))
            except FrameError as exc:
                outcomes.append(exc.reason)  # type: ignore[arg-type]
        assert outcomes[0] == outcomes[1]
        assert rx.reference("LeadObject") == twin.reference("LeadObject")


def test_only_time_resynchronises_the_counter() -> None:
    """A sender that restarted (a new counter sequence) is confirmed once its old stream
    has been silent for ``resync``, over SYNC_PERIODS periods; refused frames before that
    never resynchronise."""
    tx, rx = Codec(), receiver()
    for k in range(11):  # counters 0..10
        rx.accept(lead(tx, 9.0 + 0.1 * k), 9.0 + 0.1 * k + 0.01)
    restarted = Codec()
    for j in range(3):  # counters 0, 1, 2 at 10.1, 10.2, 10.3: within RESYNC of 10.01
        t = 10.1 + 0.1 * j
        assert reason(rx, lead(restarted, t), t + 0.01).reason is Reason.COUNTER_SKIPPED
        assert rx.reference("LeadObject")[:2] == (10, 10.01)  # type: ignore[index]
    assert rx.pending("LeadObject") is None
    for j in range(SYNC_PERIODS - 1):  # counter 3 on, from 0.39 s after: pending
        t = 10.4 + 0.1 * j
        exc = reason(rx, lead(restarted, t), t + 0.01)
        assert exc.reason is Reason.UNCONFIRMED and not exc.foreign
        assert rx.reference("LeadObject")[:2] == (10, 10.01)  # type: ignore[index]
        assert rx.pending("LeadObject") == (3 + j, t + 0.01, 1 + j)
    t = 10.4 + 0.1 * (SYNC_PERIODS - 1)
    confirmed = 3 + SYNC_PERIODS - 1
    assert rx.accept(lead(restarted, t), t + 0.01).signals["Counter"] == confirmed
    assert rx.reference("LeadObject")[0] == confirmed  # type: ignore[index]
    assert rx.pending("LeadObject") is None


# ---------------------------------------------------------------------- freshness, no wrap


def test_a_stretch_replayed_a_whole_wrap_later_fails_the_crc() -> None:
    """SampleTime repeats after 65.536 s; the CRC covers the epoch, so frames recorded one
    wrap earlier are refused (CRC_MISMATCH 255 times in 256; the rest by counter or
    freshness), while the genuine frames around them are taken."""
    tx, rx = Codec(), receiver()
    recorded = [lead(tx, 5.0 + 0.1 * k) for k in range(160)]  # 16 s recorded
    for k, msg in enumerate(recorded):
        rx.accept(msg, 5.0 + 0.1 * k + 0.01)
    reasons: dict[Reason, int] = {}
    for k, old in enumerate(recorded):
        t = 5.0 + 65.536 + 0.1 * k
        genuine = lead(tx, t)  # the genuine frame of that period (after 50 s of silence,
        if k < SYNC_PERIODS - 1:  # its sequence confirmed first) ...
            assert reason(rx, genuine, t + 0.01).reason is Reason.UNCONFIRMED
        else:
            rx.accept(genuine, t + 0.01)
        exc = reason(rx, old, t + 0.02)  # ... and the replayed one, same stamp
        reasons[exc.reason] = reasons.get(exc.reason, 0) + 1
    assert sum(reasons.values()) == 160
    assert reasons.get(Reason.CRC_MISMATCH, 0) >= 150
    assert epoch(5.0) == 0 and epoch(70.6) == 1


def test_the_epoch_is_plain_profile_2_in_the_first_wrap() -> None:
    from cantools.autosar import check_profile2_crc

    msg = lead(Codec(), 12.3)
    assert check_profile2_crc(bytes(msg.data), 0x12)
    later = lead(Codec(), 12.3 + 65.536)
    assert later.data[1:] == msg.data[1:] and later.data[0] != msg.data[0]


# ---------------------------------------------------------------------- two senders


def test_frames_of_a_second_sender_are_marked_foreign_repeats_are_not() -> None:
    tx, rx = Codec(), receiver()
    t = 20.0
    first = lead(tx, t)
    rx.accept(first, t + 0.01)
    assert not reason(rx, first, t + 0.02).foreign  # a bit-identical repeat (a gateway)
    fake = raw(t, first.data[1] & 0x0F, Distance=80.0)  # same counter, other data
    exc = reason(rx, fake, t + 0.02)
    assert exc.reason is Reason.COUNTER_REPEATED and exc.foreign
    ahead = raw(t, ((first.data[1] & 0x0F) + 8) % 16)
    assert reason(rx, ahead, t + 0.02).foreign
    junk = raw(t, (first.data[1] & 0x0F) + 1, Distance=300.0)
    assert not reason(rx, junk, t + 0.02).foreign  # a value error: not a sequence
    quiet = receiver()  # no stream alive yet: nothing to be foreign to
    quiet.accept(first, t + 0.01)
    assert not reason(quiet, fake, t + 0.01 + RESYNC + 0.1).foreign


# ---------------------------------------------------------------------- SecOC


def secoc_pair() -> tuple[Codec, Authenticator, Receiver]:
    pytest.importorskip("cryptography", reason="the secoc extra is not installed")
    auth = Authenticator(KEY)
    return Codec(), auth, receiver(auth)


def test_secoc_frames_with_their_mac_are_accepted() -> None:
    tx, auth, rx = secoc_pair()
    for k in range(20):
        t = 50.0 + 0.1 * k
        msg = lead(tx, t)
        mac = auth.frame("LeadObject", msg, t)
        assert mac.arbitration_id == msg.arbitration_id + 1 and mac.data[:2] == msg.data[6:8]
        assert rx.accept(mac, t + 0.01).name == "LeadObjectMac"
        assert rx.accept(msg, t + 0.01).signals["Distance"] == 40.0


def test_secoc_refusals_change_nothing() -> None:
    """Without a MAC, with a forged payload under a genuine MAC, with another key, and a
    frame and its MAC replayed a whole wrap later: AUTH_FAILED (or the CRC), nothing moves."""
    tx, auth, rx = secoc_pair()
    other = Authenticator(bytes(16))
    t = 3.0
    first = lead(tx, t)
    rx.accept(auth.frame("LeadObject", first, t), t + 0.01)
    rx.accept(first, t + 0.01)
    for k in range(1, 10):
        t = 3.0 + 0.1 * k
        msg = lead(tx, t)
        before = rx.reference("LeadObject")
        assert reason(rx, msg, t + 0.01).reason is Reason.AUTH_FAILED  # no MAC yet
        rx.accept(other.frame("LeadObject", msg, t), t + 0.01)
        assert reason(rx, msg, t + 0.01).reason is Reason.AUTH_FAILED  # the wrong key
        forged = raw(t, msg.data[1] & 0x0F, Distance=90.0)
        rx.accept(auth.frame("LeadObject", msg, t), t + 0.01)  # genuine MAC ...
        assert reason(rx, forged, t + 0.01).reason is Reason.AUTH_FAILED  # ... other data
        assert rx.reference("LeadObject") == before
        assert rx.accept(msg, t + 0.01).signals["Distance"] == 40.0
    # a recorded frame and its MAC, replayed one wrap later with a CRC valid for that epoch
    t_old, t_new = 3.5, 3.5 + 65.536
    old = lead(Codec(), t_old)
    mac = auth.frame("LeadObject", old, t_old)
    replay = raw(t_new, (rx.reference("LeadObject")[0] + 1) % 16)  # type: ignore[index]
    assert replay.data[6:8] == old.data[6:8]
    rx.accept(mac, t_new)
    assert reason(rx, replay, t_new + 0.01).reason is Reason.AUTH_FAILED


def test_key_files_are_checked_and_the_key_never_shown(tmp_path, caplog) -> None:
    good = tmp_path / "key.hex"
    good.write_text("# the test key\n" + KEY.hex() + "\n")
    assert load_key(good) == KEY
    assert KEY.hex() not in repr(Authenticator(KEY))
    for text, needle in (
        ("zz" * 16, ":1: not a hex string"),
        ("00" * 15, ":1: a key of 15 bytes"),
        ("", "expected exactly one key line, found 0"),
        ("00" * 16 + "\n" + "11" * 16, "found 2"),
    ):
        bad = tmp_path / "bad.hex"
        bad.write_text(text)
        with pytest.raises(KeyFileError, match=needle) as info:
            load_key(bad)
        assert str(bad) in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(KeyFileError, match="cannot read"):
        load_key(tmp_path / "missing.hex")
    with caplog.at_level(logging.DEBUG):
        tx, auth, rx = secoc_pair()
        msg = lead(tx, 1.0)
        rx.accept(auth.frame("LeadObject", msg, 1.0), 1.01)
        rx.accept(msg, 1.01)
    assert KEY.hex() not in caplog.text


def test_freshness_refuses_replayed_and_future_frames_and_survives_silence() -> None:
    tx, rx = Codec(), receiver()
    first = lead(tx, 10.0)
    assert rx.accept(first, 10.02).instant == pytest.approx(10.0)
    again = raw(10.0, 1)  # the next counter, the same stamp
    assert reason(rx, again, 10.1).reason is Reason.NOT_FRESH
    older = raw(9.5, 1, sample_time=stamp(9.5))
    assert reason(rx, older, 10.1).reason is Reason.NOT_FRESH  # a replay
    future = raw(10.2, 1)
    exc = reason(rx, future, 10.1)  # 100 ms ahead of the clock
    assert exc.reason is Reason.FROM_FUTURE and exc.signal == "SampleTime"
    assert rx.accept(raw(10.1004, 1), 10.1).instant == pytest.approx(10.1)  # within the error
    # 40 s of silence, longer than half the wrap: still in order, a new sequence again
    for k in range(SYNC_PERIODS - 1):
        assert reason(rx, raw(50.2 + 0.1 * k, 9 + k), 50.21 + 0.1 * k).reason is Reason.UNCONFIRMED
    t = 50.2 + 0.1 * (SYNC_PERIODS - 1)
    assert rx.accept(raw(t, 9 + SYNC_PERIODS - 1), t + 0.01).instant == pytest.approx(t)


def test_replaying_the_last_16_frames_continues_the_counter_but_not_the_time() -> None:
    """The counter alone cannot tell a replay of the last 16 frames; SampleTime can."""
    tx, rx = Codec(), receiver()
    frames = [lead(tx, k / 10) for k in range(32)]
    for k in range(16, 32):
        rx.accept(frames[k], k / 10 + 0.01)
    refused = {Reason.NOT_FRESH, Reason.COUNTER_SKIPPED}  # the reference does not move
    for j, frame in enumerate(frames[16:32]):  # replayed: every counter in sequence
        assert reason(rx, frame, (32 + j) / 10 + 0.01).reason in refused
    assert reason(rx, frames[16], 3.21).reason is Reason.NOT_FRESH


# ---------------------------------------------------------------------- after a drop


def drop_then_genuine(rx: Receiver, tx: Codec, t0: float, periods: int) -> list[Reason | str]:
    """The genuine LeadObject of ``periods`` periods from ``t0``, the first after a drop in
    the monitor's queue: each outcome, the reason or "accepted"."""
    out: list[Reason | str] = []
    for k in range(periods):
        t = t0 + k * PERIOD
        try:
            rx.accept(lead(tx, t), t + 0.01, after_drop=k == 0)
        except FrameError as exc:
            assert not exc.foreign
            out.append(exc.reason)
        else:
            out.append("accepted")
    return out


def test_after_a_drop_no_frame_is_trusted_until_its_sequence_is_confirmed() -> None:
    """The monitor's queue dropped frames of the id (``after_drop``): the next frame, with
    any counter, is not accepted by itself (UNCONFIRMED, its values unused, not a second
    sender: the jump may be the queue's); the genuine sequence is accepted again at its
    SYNC_PERIODS-th period; without the flag the same jump is refused as a second sender's."""
    tx, rx = Codec(), receiver()
    for k in range(5):
        rx.accept(lead(tx, 1.0 + k * PERIOD), 1.0 + k * PERIOD + 0.01)
    before = rx.reference("LeadObject")
    assert before is not None
    forged = raw(1.5, (before[0] + 9) % 16, Distance=90.0)  # a flood's frame, 9 ahead
    exc = reason(rx, forged, 1.51)
    assert exc.reason is Reason.COUNTER_SKIPPED and exc.foreign
    exc = reason_after_drop(rx, forged, 1.51)
    assert exc.reason is Reason.UNCONFIRMED and not exc.foreign
    assert rx.reference("LeadObject") == before  # its values, counter, stamp: unused
    stale = reason_after_drop(rx, raw(1.35, (before[0] + 3) % 16), 1.51)
    assert stale.reason is Reason.NOT_FRESH and not stale.foreign
    tx.encode("LeadObject", {**LEAD, "SampleTime": stamp(1.5)}, sampled=1.5)  # dropped
    outcomes = drop_then_genuine(rx, tx, 1.6, SYNC_PERIODS + 1)
    assert outcomes == [Reason.UNCONFIRMED] * (SYNC_PERIODS - 1) + ["accepted"] * 2
    assert rx.reference("LeadObject")[0] == (before[0] + 1 + SYNC_PERIODS + 1) % 16  # type: ignore[index]


def test_a_burst_or_a_flood_never_confirms_itself() -> None:
    """Frames of one period extend the pending sequence but count as one period (a sender
    catching up after a stall is confirmed over the next periods); a drop restarts it, so
    a flood with its own counter sequence that overflows the queue every period is never
    accepted, however many of its frames continue one another."""
    rx = receiver()
    rx.accept(raw(2.0, 0), 2.01)
    counter = 5
    for k in range(1, 30):  # the flood: 16 kept a period, the first after a drop
        now = 2.0 + k * PERIOD + 0.01
        for j in range(16):
            t = 2.0 + k * PERIOD - (15 - j) / 1000.0
            exc = rx_refused(rx, raw(t, counter, Distance=90.0), now, after_drop=j == 0)
            assert exc.reason is Reason.UNCONFIRMED and not exc.foreign
            counter = (counter + 1) % 16
        assert rx.pending("LeadObject") == ((counter - 1) % 16, now, 1)
    assert rx.reference("LeadObject")[0] == 0  # type: ignore[index]
    # the flood ends: its last period is the first of the periods that confirm it
    for k in range(30, 28 + SYNC_PERIODS):
        t = 2.0 + k * PERIOD
        assert reason(rx, raw(t, counter), t + 0.01).reason is Reason.UNCONFIRMED
        counter = (counter + 1) % 16
    t = 2.0 + (28 + SYNC_PERIODS) * PERIOD
    assert rx.accept(raw(t, counter), t + 0.01).signals["Counter"] == counter


def test_two_interleaved_sequences_after_a_drop_are_two_senders() -> None:
    """A flood that carries its own sequence while the genuine frames still reach the
    receiver: each break of the pending sequence is a second sender's (FaultSender for
    the monitor), not a resynchronisation, and neither sequence is ever accepted."""
    tx, rx = Codec(), receiver()
    rx.accept(lead(tx, 3.0), 3.01)
    counter, foreign = 9, 0
    for k in range(1, 10):
        now = 3.0 + k * PERIOD + 0.01
        frames = [raw(3.0 + k * PERIOD - 0.002, counter, Distance=90.0), lead(tx, 3.0 + k * PERIOD)]
        counter = (counter + 1) % 16
        for j, msg in enumerate(frames):
            exc = rx_refused(rx, msg, now, after_drop=j == 0)
            assert exc.reason is Reason.UNCONFIRMED
            foreign += exc.foreign
    assert foreign == 9  # every genuine frame breaks the forged one's sequence
    assert rx.reference("LeadObject")[:2] == (0, 3.01)  # type: ignore[index]


@pytest.mark.parametrize("why", [
    Reason.CRC_MISMATCH, Reason.OUT_OF_RANGE, Reason.WRONG_LENGTH, Reason.MALFORMED,
    Reason.UNKNOWN_ID, Reason.COUNTER_REPEATED, Reason.NOT_FRESH, Reason.FROM_FUTURE,
])  # fmt: skip
def test_a_rejected_frame_leaves_the_pending_sequence_alone(why: Reason) -> None:
    """While a sequence is pending (after a drop), a refused frame (every reason but
    UNCONFIRMED; a repeat is a bit-identical copy of the pending frame, a frame not fresh
    one older than the last accepted) moves neither the reference nor the pending
    sequence: the genuine sequence is confirmed in the same period as a twin's."""
    # The stream of test_a_rejected_frame_changes_nothing, but with a sequence pending: the
    # bad frames, the state compared and the twin's outcomes (UNCONFIRMED) are its own.
    tx, rx, twin = Codec(), receiver(), receiver()
    previous = None
    for k in range(12):
        t = 40.0 + k * PERIOD
        genuine = lead(tx, t)
        now = t + 0.03
        pending = rx.pending("LeadObject")
        if pending is not None:
            assert previous is not None
            fresh = rx.reference("LeadObject")[2]  # type: ignore[index]
            bad = {
                **bad_frames(tx, t, pending[0]),
                Reason.COUNTER_REPEATED: previous,
                Reason.NOT_FRESH: raw(t, (pending[0] + 1) % 16, sample_time=stamp(fresh)),
            }[why]
            before = rx.reference("LeadObject"), pending
            assert reason(rx, bad, now).reason is why
            assert (rx.reference("LeadObject"), rx.pending("LeadObject")) == before
        outcomes = []
        for r in (rx, twin):
            try:
                outcomes.append(r.accept(genuine, now, after_drop=k == 5))
            except FrameError as exc:
                outcomes.append(exc.reason)  # type: ignore[arg-type]
        assert outcomes[0] == outcomes[1]
        assert rx.reference("LeadObject") == twin.reference("LeadObject")
        assert rx.pending("LeadObject") == twin.pending("LeadObject")
        if k in range(5, 4 + SYNC_PERIODS):
            assert outcomes[0] is Reason.UNCONFIRMED
        previous = genuine
    assert rx.pending("LeadObject") is None


def reason_after_drop(rx: Receiver, msg: can.Message, now: float) -> FrameError:
    return rx_refused(rx, msg, now, after_drop=True)


def rx_refused(rx: Receiver, msg: can.Message, now: float, after_drop: bool) -> FrameError:
    with pytest.raises(FrameError) as info:
        rx.accept(msg, now, after_drop=after_drop)
    return info.value
