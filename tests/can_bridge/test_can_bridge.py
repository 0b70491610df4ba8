"""Tests of can_bridge: the shipped DBC, the E2E codec, and bus opening (python-can virtual)."""

from __future__ import annotations

import math
import pickle
import uuid

import can
import cantools
import pytest
from cantools.autosar import apply_profile2_crc
from crccheck.crc import Crc8Autosar
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from safeacc import can_bridge
from safeacc.can_bridge import BusError, Codec, FrameError, Reason, database, open_bus

SETTINGS = settings(derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow])

FLAG = ("-", 0, 1, 1)
"""A one-bit signal."""
# The camera's frame carries the radar's signals: one table for both.
LEAD_SIGNALS = {
    "Valid": FLAG,
    "Distance": ("m", 0, 250, 0.01),
    "RelativeSpeed": ("m/s", -60, 60, 0.01),
    "SampleTime": ("ms", 0, 65535, 1),
}

# name -> signal -> (unit, minimum, maximum, resolution); the public contract of the DBC,
# written out signal by signal (not read from the DBC or the code): what the DBC is held to.
REQUIRED: dict[str, dict[str, tuple[str, float, float, float]]] = {
    "LeadObject": {**LEAD_SIGNALS, "TrackId": ("-", 0, 7, 1)},
    "LeadCamera": LEAD_SIGNALS,
    "EgoState": {
        "Speed": ("m/s", 0, 80, 0.01),
        "Accel": ("m/s^2", -20, 20, 0.01),
        "SampleTime": ("ms", 0, 65535, 1),
    },
    "AdvancedCommand": {
        "TargetSpeed": ("m/s", 0, 100, 0.01),
    },
    "SpeedCommand": {
        "TargetSpeed": ("m/s", 0, 80, 0.01),
        "AccelRequest": ("m/s^2", -20, 20, 0.01),
        "Mode": ("-", 0, 4, 1),
    },
    "MonitorStatus": {
        "VMax": ("m/s", 0, 102.3, 0.1),
        "VSafe": ("m/s", 0, 102.3, 0.1),
        "VAdvanced": ("m/s", 0, 102.3, 0.1),
        # Spelled out, not monitor.outputs.FAULT_BITS: this table pins the DBC's contract
        # apart from the code that sends it (test_units checks FAULT_BITS against the DBC).
        **dict.fromkeys(
            (
                "FaultLeadStale",
                "FaultEgoStale",
                "FaultAdvancedStale",
                "FaultMpc",
                "FaultModel",
                "FaultRejected",
                "FaultLead",
                "FaultLatency",
                "FaultLag",
                "FaultBrake",
                "FaultSender",
                "TakeOverRequest",
            ),
            FLAG,
        ),
        "RejectedFrames": ("frames", 0, 255, 1),
    },
    # The ACC's driver messages (issue 14, safeacc.monitor.driver).
    "DriverInput": {
        **dict.fromkeys(
            (
                "MainSwitch",
                "SetButton",
                "ResumeButton",
                "CancelButton",
                "SpeedUpButton",
                "SpeedDownButton",
                "GapButton",
                "BrakePressed",
                "GasPressed",
            ),
            FLAG,
        ),
        "DriverAccel": ("m/s^2", -20, 20, 0.01),
        "SampleTime": ("ms", 0, 65535, 1),
    },
    "AccStatus": {
        "State": ("-", 0, 5, 1),
        "SetSpeed": ("m/s", 0, 80, 0.01),
        "TimeGap": ("s", 0, 2.55, 0.01),
        "TargetDetected": FLAG,
        "TakeOverRequest": FLAG,
        "FCW": FLAG,
        "TimeGapSetting": ("-", 0, 3, 1),
        "DriverDemand": FLAG,
        "GapTarget": ("m", 0, 655.35, 0.01),
    },
}
MODES = {0: "MPC", 1: "SAFE", 2: "VMAX", 3: "EMERGENCY", 4: "FAULT"}
EGO = {"Speed": 1.0, "Accel": 0.0, "SampleTime": 0.0}

# One valid, physically plausible value set per message.
SAMPLES: dict[str, dict[str, float | int | str]] = {
    "LeadObject": {
        "Valid": 1,
        "TrackId": 5,
        "Distance": 42.17,
        "RelativeSpeed": -3.21,
        "SampleTime": 1234,
    },
    "LeadCamera": {"Valid": 1, "Distance": 42.17, "RelativeSpeed": -3.21, "SampleTime": 1234},
    "EgoState": {"Speed": 27.78, "Accel": -1.5, "SampleTime": 65535},
    "AdvancedCommand": {"TargetSpeed": 60.0},
    "SpeedCommand": {"TargetSpeed": 25.0, "AccelRequest": -2.25, "Mode": "SAFE"},
    "MonitorStatus": {
        "VMax": 31.4,
        "VSafe": 25.0,
        "VAdvanced": 60.0,
        "FaultLeadStale": 0,
        "FaultEgoStale": 0,
        "FaultAdvancedStale": 1,
        "FaultMpc": 0,
        "FaultModel": 0,
        "FaultRejected": 1,
        "FaultLead": 1,
        "FaultLatency": 0,
        "FaultLag": 1,
        "FaultBrake": 0,
        "FaultSender": 1,
        "TakeOverRequest": 0,
        "RejectedFrames": 3,
    },
    "DriverInput": {
        "MainSwitch": 1,
        "SetButton": 0,
        "ResumeButton": 1,
        "CancelButton": 0,
        "SpeedUpButton": 0,
        "SpeedDownButton": 1,
        "GapButton": 0,
        "BrakePressed": 0,
        "GasPressed": 1,
        "DriverAccel": -3.21,
        "SampleTime": 4321,
    },
    "AccStatus": {
        "State": "FOLLOW",
        "SetSpeed": 27.5,
        "TimeGap": 1.8,
        "TargetDetected": 1,
        "TakeOverRequest": 0,
        "FCW": 1,
        "TimeGapSetting": 2,
        "DriverDemand": 0,
        "GapTarget": 54.32,
    },
}


def msg_of(name: str) -> cantools.database.can.Message:
    return database().get_message_by_name(name)


def raw_frame(name: str, counter: int, *, scaling: bool = True, **signals: float) -> can.Message:
    """A CRC-correct frame with the given counter, built with cantools directly (no range check)."""
    m = msg_of(name)
    values = {s.name: 0 for s in m.signals} | signals | {"CRC": 0, "Counter": counter}
    payload = m.encode(values, scaling=scaling, strict=False)
    data = apply_profile2_crc(payload, can_bridge.data_id(m))
    return can.Message(arbitration_id=m.frame_id, is_extended_id=False, data=bytes(data))


def assert_close(name: str, sent: dict, got: dict) -> None:
    for sig, value in sent.items():
        resolution = REQUIRED[name][sig][3]
        if isinstance(value, str):
            assert got[sig] == value, sig
        else:
            assert got[sig] == pytest.approx(value, abs=resolution / 2 + 1e-9), sig


# ---------------------------------------------------------------------------------------- DBC


def test_database_is_cached_and_matches_dbc_path():
    db = database()
    assert db is database()
    assert can_bridge.DBC_PATH.is_file()
    from_file = cantools.database.load_file(str(can_bridge.DBC_PATH))
    assert [m.name for m in from_file.messages] == [m.name for m in db.messages]


MAC_MESSAGES = {"LeadObjectMac": "LeadObject", "EgoStateMac": "EgoState"}
"""The SecOC MAC messages and the message each authenticates (no E2E of their own)."""


def e2e_messages() -> list[cantools.database.can.Message]:
    return [m for m in database().messages if m.name not in MAC_MESSAGES]


def test_dbc_has_exactly_the_required_messages():
    assert {m.name for m in e2e_messages()} == set(REQUIRED)
    for mac, target in MAC_MESSAGES.items():
        m = msg_of(mac)
        assert can_bridge.dbc.authenticates(m) == target
        assert m.frame_id == msg_of(target).frame_id + 1 and m.length == 8
        assert [(s.name, s.start, s.length) for s in m.signals] == [
            ("Link", 0, 16), ("Mac", 16, 48),
        ]  # fmt: skip


@pytest.mark.parametrize("name", sorted(REQUIRED))
def test_dbc_message_contract(name):
    m = msg_of(name)
    assert m.length == 8
    assert not m.is_extended_frame and not m.is_fd and m.frame_id <= 0x7FF
    assert m.cycle_time == 100  # ms = the control period 0.1 s
    assert m.comment and "E2E" in m.comment
    assert 0 <= can_bridge.data_id(m) <= 255
    expected = {"CRC", "Counter", *REQUIRED[name]}
    assert {s.name for s in m.signals} == expected
    crc, counter = m.get_signal_by_name("CRC"), m.get_signal_by_name("Counter")
    assert (crc.start, crc.length, crc.byte_order) == (0, 8, "little_endian")
    assert (counter.start, counter.length, counter.byte_order) == (8, 4, "little_endian")
    for s in m.signals:
        assert s.unit, f"{name}.{s.name} has no unit"
        assert s.minimum is not None and s.maximum is not None, s.name
        assert s.comment, f"{name}.{s.name} has no comment"
    for sig, (unit, lo, hi, resolution) in REQUIRED[name].items():
        s = m.get_signal_by_name(sig)
        assert (s.unit, s.minimum, s.maximum) == (unit, lo, hi), sig
        assert s.scale == pytest.approx(resolution), sig


def test_dbc_ids_and_data_ids_are_unique():
    messages = e2e_messages()
    assert len({m.frame_id for m in database().messages}) == len(database().messages)
    assert len({can_bridge.data_id(m) for m in messages}) == len(messages)


def test_dbc_choices():
    mode = msg_of("SpeedCommand").get_signal_by_name("Mode")
    assert {k: str(v) for k, v in mode.choices.items()} == MODES
    valid = msg_of("LeadObject").get_signal_by_name("Valid")
    assert set(valid.choices) == {0, 1} and valid.length == 1


def test_dbc_signed_signals():
    for name, sig in [
        ("LeadObject", "RelativeSpeed"),
        ("EgoState", "Accel"),
        ("SpeedCommand", "AccelRequest"),
    ]:
        assert msg_of(name).get_signal_by_name(sig).is_signed


def test_advanced_command_range_admits_absurd_requests():
    # The monitor, not the codec, must cap an absurd 60 m/s request.
    assert msg_of("AdvancedCommand").get_signal_by_name("TargetSpeed").maximum >= 60
    frame = Codec().encode("AdvancedCommand", {"TargetSpeed": 60.0})
    assert Codec().decode(frame)["TargetSpeed"] == 60.0


# ----------------------------------------------------------------------------------- encoding


def test_crc_is_autosar_profile2_over_bytes_1_to_7_and_data_id():
    assert Crc8Autosar.calc(b"123456789") == 0xDF  # CRC-8/AUTOSAR check value
    for name, values in SAMPLES.items():
        frame = Codec().encode(name, values)
        data = bytes(frame.data)
        did = can_bridge.data_id(msg_of(name))
        assert data[0] == Crc8Autosar.calc(data[1:] + bytes([did]))


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_round_trip_every_message(name):
    tx, rx = Codec(), Codec()
    frame = tx.encode(name, SAMPLES[name])
    assert frame.arbitration_id == msg_of(name).frame_id
    assert not frame.is_extended_id and frame.dlc == 8 and len(frame.data) == 8
    got = rx.decode(frame)
    assert "CRC" not in got
    assert set(got) == {"Counter", *REQUIRED[name]}
    assert got["Counter"] == 0
    assert_close(name, SAMPLES[name], got)


def test_counter_advances_and_wraps():
    tx, rx = Codec(), Codec()
    for i in range(40):
        frame = tx.encode("EgoState", {"Speed": i * 0.5, "Accel": 0.0, "SampleTime": 0.0})
        assert frame.data[1] & 0x0F == i % 16
        assert rx.decode(frame)["Counter"] == i % 16


def test_counters_are_per_message():
    tx, rx = Codec(), Codec()
    for _ in range(3):
        rx.decode(tx.encode("EgoState", SAMPLES["EgoState"]))
    first_lead = rx.decode(tx.encode("LeadObject", SAMPLES["LeadObject"]))
    assert first_lead["Counter"] == 0


def test_decoded_value_types():
    tx, rx = Codec(), Codec()
    lead = rx.decode(
        tx.encode("LeadObject", {"Valid": True, "Distance": 5, "RelativeSpeed": 0, "SampleTime": 0})
    )
    assert lead["Valid"] == 1 and type(lead["Valid"]) is int
    assert type(lead["Distance"]) is float
    status = rx.decode(tx.encode("MonitorStatus", SAMPLES["MonitorStatus"]))
    assert type(status["FaultRejected"]) is int and type(status["RejectedFrames"]) is int
    for mode_in in ("EMERGENCY", 3):
        cmd = rx.decode(
            tx.encode("SpeedCommand", {"TargetSpeed": 0, "AccelRequest": -12, "Mode": mode_in})
        )
        assert cmd["Mode"] == "EMERGENCY" and type(cmd["Mode"]) is str


def test_decoded_values_lie_on_the_resolution_grid():
    # 1023 * 0.1 is 102.30000000000001 in binary floating point; the codec reports 102.3.
    values = dict(SAMPLES["MonitorStatus"], VMax=102.3)
    got = Codec().decode(Codec().encode("MonitorStatus", values))
    assert got["VMax"] == 102.3
    raw_max = raw_frame("MonitorStatus", 0, scaling=False, VMax=1023, VSafe=1, VAdvanced=7)
    got = Codec().decode(raw_max)
    assert (got["VMax"], got["VSafe"], got["VAdvanced"]) == (102.3, 0.1, 0.7)


def test_range_edges_are_accepted():
    tx, rx = Codec(), Codec()
    for lo_hi in (0, 1):
        values = {s: REQUIRED["LeadObject"][s][1 + lo_hi] for s in REQUIRED["LeadObject"]}
        got = rx.decode(tx.encode("LeadObject", values))
        assert got["Distance"] == values["Distance"]
        assert got["RelativeSpeed"] == values["RelativeSpeed"]


def test_a_signal_with_a_start_value_may_be_omitted():
    """LeadObject's TrackId has GenSigStartValue 0 in the DBC: a sender without a tracker
    (and every frame recorded before the signal existed) leaves it out; the frame is
    byte for byte the one with TrackId 0. Signals without a start value stay required."""
    lead = {"Valid": 1, "Distance": 42.0, "RelativeSpeed": -1.5, "SampleTime": 1234}
    without, with_0 = (
        Codec().encode("LeadObject", lead),
        Codec().encode("LeadObject", {**lead, "TrackId": 0}),
    )
    assert without.data == with_0.data
    assert Codec().decode(without)["TrackId"] == 0
    assert Codec().decode(Codec().encode("LeadObject", {**lead, "TrackId": 5}))["TrackId"] == 5
    with pytest.raises(ValueError, match="missing \\['Distance'\\]"):
        Codec().encode("LeadObject", {k: v for k, v in lead.items() if k != "Distance"})


@pytest.mark.parametrize(
    ("name", "signals", "exc", "needle"),
    [
        ("Nope", {}, ValueError, "Nope"),
        ("EgoState", {"Speed": 1.0, "SampleTime": 0.0}, ValueError, "Accel"),
        ("EgoState", {**EGO, "Jerk": 0.0}, ValueError, "Jerk"),
        ("EgoState", {**EGO, "CRC": 0}, ValueError, "CRC"),
        ("EgoState", {**EGO, "Counter": 3}, ValueError, "Counter"),
        ("EgoState", {"Speed": "fast", "Accel": 0.0, "SampleTime": 0.0}, ValueError, "Speed"),
        ("EgoState", {"Speed": None, "Accel": 0.0, "SampleTime": 0.0}, TypeError, "Speed"),
        (
            "SpeedCommand",
            {"TargetSpeed": 1, "AccelRequest": 0, "Mode": "TURBO"},
            ValueError,
            "TURBO",
        ),
    ],
)
def test_encode_refuses_api_misuse(name, signals, exc, needle):
    with pytest.raises(exc, match=needle):
        Codec().encode(name, signals)


@pytest.mark.parametrize(
    ("name", "signals", "reason", "signal"),
    [
        ("EgoState", {**EGO, "Speed": math.nan}, Reason.NOT_FINITE, "Speed"),
        ("EgoState", {**EGO, "Accel": math.inf}, Reason.NOT_FINITE, "Accel"),
        ("EgoState", {**EGO, "Accel": -math.inf}, Reason.NOT_FINITE, "Accel"),
        ("EgoState", {**EGO, "Speed": 80.01}, Reason.OUT_OF_RANGE, "Speed"),
        ("EgoState", {**EGO, "Speed": -0.01}, Reason.OUT_OF_RANGE, "Speed"),
        ("EgoState", {**EGO, "SampleTime": 65536}, Reason.OUT_OF_RANGE, "SampleTime"),
        (
            "LeadObject",
            {"Valid": 2, "Distance": 1, "RelativeSpeed": 0, "SampleTime": 0.0},
            Reason.OUT_OF_RANGE,
            "Valid",
        ),
        (
            "SpeedCommand",
            {"TargetSpeed": 60, "AccelRequest": 0, "Mode": 5},
            Reason.OUT_OF_RANGE,
            "Mode",
        ),
        (
            "SpeedCommand",
            {"TargetSpeed": 80.5, "AccelRequest": 0, "Mode": 0},
            Reason.OUT_OF_RANGE,
            "TargetSpeed",
        ),
        ("AdvancedCommand", {"TargetSpeed": 100.01}, Reason.OUT_OF_RANGE, "TargetSpeed"),
    ],
)
def test_encode_refuses_bad_values(name, signals, reason, signal):
    with pytest.raises(FrameError) as info:
        Codec().encode(name, signals)
    err = info.value
    assert (err.reason, err.message_name, err.signal) == (reason, name, signal)
    assert reason.value in str(err) and name in str(err) and signal in str(err)


def test_refused_encode_does_not_consume_a_counter():
    tx = Codec()
    with pytest.raises(FrameError):
        tx.encode("EgoState", {"Speed": math.nan, "Accel": 0.0, "SampleTime": 0.0})
    assert tx.encode("EgoState", SAMPLES["EgoState"]).data[1] & 0x0F == 0


def test_reset_forgets_counters():
    tx, rx = Codec(), Codec()
    for _ in range(5):
        rx.decode(tx.encode("EgoState", SAMPLES["EgoState"]))
    tx.reset("EgoState")
    frame = tx.encode("EgoState", SAMPLES["EgoState"])
    assert frame.data[1] & 0x0F == 0
    with pytest.raises(FrameError) as info:
        rx.decode(frame)
    assert info.value.reason is Reason.COUNTER_SKIPPED  # 4 -> 0
    rx.reset()
    rx.decode(tx.encode("EgoState", SAMPLES["EgoState"]))  # any counter accepted again
    with pytest.raises(ValueError, match="Nope"):
        rx.reset("Nope")


# ------------------------------------------------------------------------ decoding: rejection


def good_frame(name: str = "LeadObject") -> can.Message:
    return Codec().encode(name, SAMPLES[name])


def reason_of(codec: Codec, frame: can.Message) -> Reason:
    with pytest.raises(FrameError) as info:
        codec.decode(frame)
    return info.value.reason


def test_unknown_id():
    frame = good_frame()
    frame.arbitration_id = 0x123
    with pytest.raises(FrameError) as info:
        Codec().decode(frame)
    assert info.value.reason is Reason.UNKNOWN_ID and info.value.message_name is None
    assert "0x123" in str(info.value) and "UNKNOWN_ID" in str(info.value)


@pytest.mark.parametrize("length", [0, 1, 7, 9, 64])
def test_wrong_length(length):
    data = bytes(good_frame().data) + bytes(56)
    frame = can.Message(arbitration_id=0x120, is_extended_id=False, data=data[:length])
    assert reason_of(Codec(), frame) is Reason.WRONG_LENGTH


def test_wrong_dlc_with_eight_bytes():
    frame = good_frame()
    frame.dlc = 7
    assert reason_of(Codec(), frame) is Reason.WRONG_LENGTH


@pytest.mark.parametrize("bit", range(64))
def test_any_single_bit_flip_is_a_crc_mismatch(bit):
    frame = good_frame()
    frame.data[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(FrameError) as info:
        Codec().decode(frame)
    assert info.value.reason is Reason.CRC_MISMATCH
    assert info.value.message_name == "LeadObject" and "LeadObject" in str(info.value)


def test_frame_under_another_id_fails_the_crc():
    # The data ID is part of the CRC: a payload relabelled to another id is rejected.
    frame = good_frame("EgoState")
    frame.arbitration_id = msg_of("AdvancedCommand").frame_id
    assert reason_of(Codec(), frame) is Reason.CRC_MISMATCH


def test_repeated_counter():
    tx, rx = Codec(), Codec()
    first = tx.encode("EgoState", SAMPLES["EgoState"])
    rx.decode(first)
    with pytest.raises(FrameError) as info:
        rx.decode(first)
    assert info.value.reason is Reason.COUNTER_REPEATED
    assert "EgoState" in str(info.value)
    rx.decode(tx.encode("EgoState", SAMPLES["EgoState"]))  # the sequence continues


def test_lost_frames_up_to_max_delta_are_accepted():
    """E2E Profile 2 MaxDeltaCounter (DBC attribute E2EMaxDeltaCounter = 3): up to 2 lost
    frames in a row are "some lost", counted, not refused."""
    assert can_bridge.max_delta_counter(msg_of("LeadObject")) == 3
    tx, rx = Codec(), Codec()
    frames = [tx.encode("EgoState", SAMPLES["EgoState"]) for _ in range(12)]
    rx.decode(frames[0])
    assert rx.decode(frames[2])["Counter"] == 2  # 1 lost
    assert rx.decode(frames[5])["Counter"] == 5  # 2 lost
    assert rx.lost() == {"EgoState": 3}
    assert reason_of(rx, frames[9]) is Reason.COUNTER_SKIPPED  # 3 lost: too many
    assert reason_of(rx, frames[10]) is Reason.COUNTER_SKIPPED  # refused frames move nothing
    assert rx.decode(frames[7])["Counter"] == 7  # the reference is still 5
    rx.reset("EgoState")  # the owner's timeout: any counter again
    assert rx.decode(frames[11])["Counter"] == 11


def test_a_stray_frame_does_not_poison_the_genuine_stream():
    """One extra CRC-valid frame with a wrong counter per period: it is refused and the
    reference stays on the genuine counter, so every genuine frame is accepted."""
    tx, rx = Codec(), Codec()
    for i in range(40):
        genuine = tx.encode("LeadObject", SAMPLES["LeadObject"])
        assert rx.decode(genuine)["Counter"] == i % 16
        stray = raw_frame("LeadObject", (i + 8) % 16, Valid=1, Distance=5.0)
        assert reason_of(rx, stray) is Reason.COUNTER_SKIPPED


def test_two_stray_frames_in_sequence_do_not_resynchronise_the_receiver():
    """Junk that continues its own sequence (the old rule took two such frames as a sender
    restart) never moves the reference: the genuine stream goes on being accepted."""
    tx, rx = Codec(), Codec()
    for i in range(20):
        assert rx.decode(tx.encode("EgoState", SAMPLES["EgoState"]))["Counter"] == i % 16
        for k in (8, 9):
            stray = raw_frame("EgoState", (i + k) % 16, Speed=1.0)
            assert reason_of(rx, stray) is Reason.COUNTER_SKIPPED


def test_a_value_refused_frame_with_the_next_counter_does_not_move_the_reference():
    """The collision of issue 15: CRC-valid junk with out-of-range values carrying the
    genuine sender's next counter; the genuine frame with that counter is still accepted."""
    tx, rx = Codec(), Codec()
    for i in range(40):
        junk = raw_frame("LeadObject", i % 16, Valid=1, Distance=300.0)
        assert reason_of(rx, junk) is Reason.OUT_OF_RANGE
        assert rx.decode(tx.encode("LeadObject", SAMPLES["LeadObject"]))["Counter"] == i % 16


def test_first_frame_accepted_with_any_counter():
    tx = Codec()
    frames = [tx.encode("EgoState", SAMPLES["EgoState"]) for _ in range(10)]
    assert Codec().decode(frames[9])["Counter"] == 9


def test_crc_failure_does_not_touch_counter_state():
    tx, rx = Codec(), Codec()
    rx.decode(tx.encode("EgoState", SAMPLES["EgoState"]))
    corrupt = tx.encode("EgoState", SAMPLES["EgoState"])
    corrupt.data[3] ^= 0x10
    assert reason_of(rx, corrupt) is Reason.CRC_MISMATCH
    # The retransmission/next frame (counter 1) is still "last + 1".
    assert rx.decode(raw_frame("EgoState", 1, Speed=1.0))["Counter"] == 1


def test_out_of_range_distance_encoded_raw():
    rx = Codec()
    frame = raw_frame("LeadObject", 0, scaling=False, Valid=1, Distance=30000)  # 300 m
    with pytest.raises(FrameError) as info:
        rx.decode(frame)
    err = info.value
    assert (err.reason, err.message_name, err.signal) == (
        Reason.OUT_OF_RANGE,
        "LeadObject",
        "Distance",
    )
    assert "Distance" in str(err) and "300" in str(err)
    # The frame was authentic and in sequence: the next one is accepted.
    assert rx.decode(raw_frame("LeadObject", 1, Valid=1, Distance=10.0))["Distance"] == 10.0


@pytest.mark.parametrize(
    ("name", "raw"),
    [
        ("LeadObject", {"RelativeSpeed": -6001}),
        ("EgoState", {"Speed": 8001}),
        ("EgoState", {"Accel": 2001}),
        ("SpeedCommand", {"Mode": 7}),
        ("SpeedCommand", {"TargetSpeed": 65535}),
    ],
)
def test_out_of_range_raw_values(name, raw):
    frame = raw_frame(name, 0, scaling=False, **raw)
    with pytest.raises(FrameError) as info:
        Codec().decode(frame)
    assert info.value.reason is Reason.OUT_OF_RANGE
    assert info.value.signal == next(iter(raw))


@pytest.mark.parametrize(
    "frame",
    [
        can.Message(arbitration_id=0x120, is_extended_id=True, data=bytes(8)),
        can.Message(arbitration_id=0x120, is_extended_id=False, is_remote_frame=True, dlc=8),
        can.Message(arbitration_id=0x120, is_extended_id=False, is_error_frame=True, data=bytes(8)),
        can.Message(arbitration_id=0x120, is_extended_id=False, is_fd=True, data=bytes(8)),
        can.Message(arbitration_id=0x920, is_extended_id=False, data=bytes(8)),
    ],
    ids=["extended", "remote", "error", "fd", "std-id-above-0x7ff"],
)
def test_malformed(frame):
    assert reason_of(Codec(), frame) is Reason.MALFORMED


def test_malformed_even_with_a_valid_payload():
    frame = good_frame()
    frame.is_extended_id = True
    assert reason_of(Codec(), frame) is Reason.MALFORMED


def test_frame_error_is_informative_and_picklable():
    err = FrameError(Reason.CRC_MISMATCH, "EgoState", "bad", arbitration_id=0x130)
    assert str(err) == "CRC_MISMATCH: EgoState (id 0x130): bad"
    clone = pickle.loads(pickle.dumps(err))
    assert (clone.reason, clone.message_name, clone.arbitration_id, str(clone)) == (
        err.reason,
        err.message_name,
        err.arbitration_id,
        str(err),
    )
    assert isinstance(Reason.MALFORMED, str) and Reason("MALFORMED") is Reason.MALFORMED


# --------------------------------------------------------------- codec over other databases

FLOAT_DBC = """VERSION ""
BS_:
BU_: A
BO_ 16 F: 8 A
 SG_ CRC : 0|8@1+ (1,0) [0|255] "-" A
 SG_ Counter : 8|4@1+ (1,0) [0|15] "-" A
 SG_ X : 16|32@1- (1,0) [-1000|1000] "m" A
BA_DEF_ BO_ "E2EDataID" INT 0 255;
BA_ "E2EDataID" BO_ 16 7;
SIG_VALTYPE_ 16 X : 1;
"""


def test_decode_not_finite_on_a_float_signal():
    db = cantools.database.load_string(FLOAT_DBC, database_format="dbc")
    m = db.get_message_by_name("F")
    tx, rx = Codec(db), Codec(db)
    assert rx.decode(tx.encode("F", {"X": 1.5}))["X"] == 1.5
    payload = bytearray(m.encode({"CRC": 0, "Counter": 1, "X": 0.0}))
    payload[2:6] = bytes.fromhex("0000c07f")  # float32 NaN, little-endian
    data = apply_profile2_crc(bytes(payload), 7)
    frame = can.Message(arbitration_id=16, is_extended_id=False, data=bytes(data))
    with pytest.raises(FrameError) as info:
        rx.decode(frame)
    assert (info.value.reason, info.value.signal) == (Reason.NOT_FINITE, "X")


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda s: s.replace('BA_ "E2EDataID" BO_ 16 7;\n', ""), "E2EDataID"),
        (lambda s: s.replace(" 16 ", " 2147483664 "), "11-bit"),  # 0x10 | extended flag
        (lambda s: s.replace("Counter : 8|4", "Counter : 12|4"), "Counter"),
        (lambda s: s.replace("[-1000|1000]", "[0|0]"), "range"),
    ],
    ids=["no-data-id", "extended", "counter-elsewhere", "no-range"],
)
def test_codec_refuses_databases_off_the_layout(edit, needle):
    db = cantools.database.load_string(edit(FLOAT_DBC), database_format="dbc")
    with pytest.raises(ValueError, match=needle):
        Codec(db)


# --------------------------------------------------------------------------------- hypothesis

KNOWN_IDS = [m.frame_id for m in e2e_messages()]
DATA_IDS = {m.frame_id: can_bridge.data_id(m) for m in e2e_messages()}
NAMES = {m.frame_id: m.name for m in e2e_messages()}


def signal_values(name: str) -> st.SearchStrategy[dict[str, float | int | str]]:
    parts = {}
    for sig, (_, lo, hi, resolution) in REQUIRED[name].items():
        if sig == "Mode":
            parts[sig] = st.sampled_from([*MODES.values(), *MODES])
        elif resolution == 1:
            parts[sig] = st.integers(int(lo), int(hi))
        else:
            parts[sig] = st.floats(lo, hi, allow_nan=False, allow_infinity=False)
    return st.fixed_dictionaries(parts)


@st.composite
def arbitrary_frames(draw: st.DrawFn) -> can.Message:
    """Any classic/FD/remote/error frame; biased to known ids, 8 bytes and correct CRCs so that
    the counter and range checks are reached, not only the cheap structural ones."""
    pick = draw(st.integers(0, 9))  # explicit weights: 70% known id, 20% 11-bit, 10% 29-bit
    if pick < 7:
        arbitration_id = draw(st.sampled_from(KNOWN_IDS))
    else:
        arbitration_id = draw(st.integers(0, 0x7FF if pick < 9 else 0x1FFFFFFF))
    name = NAMES.get(arbitration_id)
    if name is not None and draw(st.booleans()):
        # A legitimate frame (in-range values, any counter), perhaps with one bit flipped.
        values = draw(signal_values(name))
        if name == "SpeedCommand":
            values["Mode"] = MODES.get(values["Mode"], values["Mode"])
        data = bytearray(raw_frame(name, draw(st.integers(0, 15)), **values).data)
        flip = draw(st.one_of(st.none(), st.none(), st.integers(0, 63)))
        if flip is not None:
            data[flip // 8] ^= 1 << (flip % 8)
        data = bytes(data)
    else:
        length = draw(st.one_of(st.just(8), st.just(8), st.integers(0, 8), st.just(64)))
        data = draw(st.binary(min_size=length, max_size=length))
        if name is not None and length >= 2 and draw(st.integers(0, 3)) > 0:
            data = bytes(apply_profile2_crc(data, DATA_IDS[arbitration_id]))
    kinds = (
        draw(st.frozensets(st.sampled_from(["extended", "remote", "error", "fd"]), min_size=1))
        if draw(st.integers(0, 4)) == 0
        else frozenset()
    )
    dlc = draw(st.one_of(*[st.none()] * 5, st.integers(0, 15)))
    return can.Message(
        arbitration_id=arbitration_id,
        is_extended_id="extended" in kinds,
        is_remote_frame="remote" in kinds,
        is_error_frame="error" in kinds,
        is_fd="fd" in kinds,
        data=data,
        dlc=dlc,
    )


@settings(SETTINGS, max_examples=200)
@given(st.lists(arbitrary_frames(), min_size=1, max_size=6))
def test_decode_of_arbitrary_frames_returns_valid_values_or_frame_error(frames):
    codec = Codec()
    for frame in frames:
        try:
            values = codec.decode(frame)
        except FrameError as err:
            assert isinstance(err.reason, Reason)
            continue
        m = database().get_message_by_frame_id(frame.arbitration_id)
        assert set(values) == {"Counter", *REQUIRED[m.name]}
        assert 0 <= values["Counter"] <= 15
        for sig, value in values.items():
            s = m.get_signal_by_name(sig)
            if sig == "Mode":
                assert value in MODES.values()
                continue
            if sig == "State":  # AccStatus.State (issue 14), a choice name like Mode
                assert value in {str(c) for c in s.choices.values()}
                continue
            assert isinstance(value, int | float) and math.isfinite(value), sig
            assert s.minimum <= value <= s.maximum, sig


@SETTINGS
@given(
    st.sampled_from(sorted(REQUIRED)).flatmap(
        lambda name: st.tuples(
            st.just(name), st.lists(signal_values(name), min_size=1, max_size=20)
        )
    )
)
def test_encode_of_random_in_range_values_round_trips(case):
    name, value_sets = case
    tx, rx = Codec(), Codec()
    for i, values in enumerate(value_sets):
        got = rx.decode(tx.encode(name, values))
        assert got["Counter"] == i % 16
        expected = dict(values)
        if name == "SpeedCommand" and isinstance(values["Mode"], int):
            expected["Mode"] = MODES[values["Mode"]]
        if name == "AccStatus" and isinstance(values["State"], int):
            choices = msg_of(name).get_signal_by_name("State").choices
            expected["State"] = str(choices[values["State"]])
        assert_close(name, expected, got)


@SETTINGS
@given(st.lists(st.integers(0, 15), min_size=1, max_size=40))
def test_counter_supervision_matches_the_model(counters):
    """The model: accept an advance of 1..3 from the reference; refuse 0 as repeated,
    anything else as skipped; a refused frame never becomes the reference."""
    rx = Codec()
    last = None
    for counter in counters:
        frame = raw_frame("EgoState", counter, Speed=10.0)
        delta = None if last is None else (counter - last) % 16
        if last is None or 1 <= delta <= 3:
            expected = None
            last = counter
        elif delta == 0:
            expected = Reason.COUNTER_REPEATED
        else:
            expected = Reason.COUNTER_SKIPPED
        try:
            rx.decode(frame)
            outcome = None
        except FrameError as err:
            outcome = err.reason
        assert outcome == expected


# -------------------------------------------------------------------------------------- buses


def unique_channel() -> str:
    return f"safeacc-test-{uuid.uuid4().hex}"


def test_virtual_bus_encode_send_receive_decode():
    channel = unique_channel()
    with (
        can.Bus(interface="virtual", channel=channel) as monitor_bus,
        can.Bus(interface="virtual", channel=channel) as vehicle_bus,
    ):
        monitor, vehicle = Codec(), Codec()
        sent = []
        for i in range(20):
            name = "SpeedCommand" if i % 2 == 0 else "MonitorStatus"
            values = dict(SAMPLES[name])
            if name == "SpeedCommand":
                values["TargetSpeed"] = 20.0 + i * 0.25
            monitor_bus.send(monitor.encode(name, values))
            sent.append((name, values))
        for name, values in sent:
            received = vehicle_bus.recv(timeout=1.0)
            assert received is not None and received.channel == channel
            assert msg_of(name).frame_id == received.arbitration_id
            assert_close(name, values, vehicle.decode(received))
        assert vehicle_bus.recv(timeout=0.0) is None


def test_open_bus_virtual_with_bitrate_and_kwargs():
    channel = unique_channel()
    with (
        open_bus("virtual", channel, bitrate=500_000, receive_own_messages=True) as bus,
    ):
        bus.send(Codec().encode("EgoState", SAMPLES["EgoState"]))
        echo = bus.recv(timeout=1.0)
        assert echo is not None
        assert Codec().decode(echo)["Speed"] == pytest.approx(27.78)


def test_open_bus_follows_python_can_environment(monkeypatch):
    channel = unique_channel()
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", channel)
    with open_bus() as bus:
        assert channel in bus.channel_info


def test_open_bus_socketcan_unavailable():
    try:
        bus = open_bus(interface="socketcan", channel="vcan0")
    except BusError as err:
        assert isinstance(err, RuntimeError)
        assert "socketcan" in str(err) and "vcan0" in str(err)
        assert (err.interface, err.channel) == ("socketcan", "vcan0")
        assert isinstance(err.__cause__, OSError | can.CanError)
    else:  # a kernel with a real vcan0 (e.g. the QEMU guest): nothing to test here
        bus.shutdown()
        pytest.skip("vcan0 exists on this machine")


def test_open_bus_socketcan_missing_device():
    with pytest.raises(BusError, match=r"socketcan.*nosuchcan7"):
        open_bus(interface="socketcan", channel="nosuchcan7")


def test_open_bus_unknown_interface():
    with pytest.raises(BusError, match=r"no_such_interface.*chan-x") as info:
        open_bus(interface="no_such_interface", channel="chan-x")
    assert isinstance(info.value.__cause__, can.CanInterfaceNotImplementedError)


def test_open_bus_error_names_the_configured_interface(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "nosuchcan8")
    with pytest.raises(BusError, match=r"socketcan.*nosuchcan8"):
        open_bus()


# ---------------------------------------------------------------------------- SampleTime


def test_stamps_round_down_to_a_millisecond_and_wrap():
    assert can_bridge.stamp(0.30000000000000004) == 300.0
    assert can_bridge.stamp(0.1 * 3) == 300.0 and can_bridge.stamp(37 * 0.1) == 3700.0
    assert can_bridge.stamp(1.2346) == 1234.0  # rounded down
    assert can_bridge.stamp(65.536) == 0.0 and can_bridge.stamp(65.537) == 1.0


@given(st.floats(0.0, 2e9), st.floats(0.0, 32.0))
def test_instant_recovers_the_sample_instant(sample: float, age: float):
    at = can_bridge.instant(can_bridge.stamp(sample), sample + age)
    assert sample - 1e-3 - 1e-6 <= at <= sample + 1e-6  # the start of its millisecond
