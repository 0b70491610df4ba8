"""Shadow mode (monitor.shadow): a drive recorded from the virtual bus in lock-step, replayed
on the log's own clock, gives the same commands bit for bit; bad logs give one line."""

from __future__ import annotations

import json

import can
import pytest

from safeacc.can_bridge import Codec, database
from safeacc.cli.main import main
from safeacc.monitor import faults as F
from safeacc.monitor.__main__ import main as fast_entry
from safeacc.monitor.shadow import ShadowError, shadow
from safeacc.sim.scenarios import sudden_brake
from tests.conftest import REPO_ROOT
from tests.monitor.test_loop import CONFIG, channel, check_invariants
from tests.monitor.test_loop import Run as LoopRun

DRIVE = sudden_brake(12.0, 8.0, 12.0, duration=12.0)
"""A short drive with a hard braking of the lead (8 s period).  Fault-free, the monitor
drives it in SAFE mode, then MPC from period 83; with the faults of :data:`EXAMPLE` the
faults withhold the MPC for the rest of the drive (SAFE and EMERGENCY only)."""


def recorded(path, faults=()) -> LoopRun:
    """The drive in lock-step with bus-sim recording every frame into ``path``."""
    from safeacc.monitor import LockstepClock, Monitor, run_bus_sim

    ch = channel()
    with can.Bus(interface="virtual", channel=ch) as sim_bus, \
            can.Bus(interface="virtual", channel=ch) as mon_bus:  # fmt: skip
        clock = LockstepClock()
        monitor = Monitor(mon_bus, CONFIG, clock=clock)
        with can.Logger(str(path)) as logger, monitor:
            trace = run_bus_sim(sim_bus, DRIVE, CONFIG, clock=clock, faults=list(faults),
                                record=logger)  # fmt: skip
    return LoopRun(trace, monitor.records, monitor.stats, trace.extra["bus"], monitor)


@pytest.mark.parametrize("suffix", [".asc", ".log"])
def test_a_recorded_drive_replays_to_the_same_commands(tmp_path, suffix: str) -> None:
    path = tmp_path / f"drive{suffix}"
    live = recorded(path, [F.parse("stray-lead:60:70"), F.parse("corrupt-crc:90:92")])
    check_invariants(live)
    replay = shadow(path, CONFIG)
    key = [(r.mode, r.target_speed, r.accel_request, r.faults) for r in live.records]
    assert [(r.mode, r.target_speed, r.accel_request, r.faults) for r in replay.records] == key
    assert replay.stats.rejected == live.stats.rejected
    assert replay.stats.foreign_frames == live.stats.foreign_frames == {"LeadObject": 11}
    assert replay.periods == len(live.records)
    report = replay.report()
    assert report["modes"] == dict(live.modes())
    assert report["rejected"] == {"COUNTER_SKIPPED": 11, "CRC_MISMATCH": 3, "UNCONFIRMED": 1}
    # every period: LeadObject, EgoState (+ 11 strays) in; SpeedCommand, MonitorStatus out
    assert report["input_frames"] == 2 * replay.periods + 11
    assert report["other_frames"] == 2 * replay.periods


class PlayerTime:
    """``time`` for python-can's ``MessageSync`` on a virtual clock: ``sleep`` advances
    ``perf_counter`` and is summed, nothing waits."""

    def __init__(self) -> None:
        self.now = 1000.0
        self.slept = 0.0

    def perf_counter(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds
        self.slept += seconds


def test_a_real_time_replay_paces_the_log_and_commands_the_same(tmp_path, monkeypatch) -> None:
    """``real_time``: the frames come at the log's own pace (python-can's MessageSync on a
    virtual clock here: its sleeps add up to the log's span) and the commands are the
    fast replay's, bit for bit (the periods are still released by the log's clock)."""
    import can.io.player

    path = tmp_path / "drive.asc"
    recorded(path)
    fast = shadow(path, CONFIG)
    player = PlayerTime()
    monkeypatch.setattr(can.io.player, "time", player)
    paced = shadow(path, CONFIG, real_time=True)
    stamps = [m.timestamp for m in can.LogReader(path)]
    # (MessageSync does not sleep less than 0.1 ms: the last command is 0.1 ms after a frame)
    assert player.slept == pytest.approx(stamps[-1] - stamps[0], abs=2e-4)
    key = [(r.mode, r.target_speed, r.accel_request, r.faults) for r in fast.records]
    assert [(r.mode, r.target_speed, r.accel_request, r.faults) for r in paced.records] == key
    assert paced.report() == fast.report()
    out = tmp_path / "paced"  # the flag of `safeacc replay` and `monitor --shadow`
    assert main(["replay", str(path), "--out", str(out), "--real-time"]) == 0
    assert json.loads((out / "report.json").read_text()) == fast.report()


def test_the_cli_writes_the_commands_and_a_report(tmp_path) -> None:
    path = tmp_path / "drive.asc"
    live = recorded(path)
    out = tmp_path / "shadow"
    assert main(["monitor", "--shadow", str(path), "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["periods"] == len(live.records)
    assert report["modes"] == dict(live.modes())
    commands = [m for m in can.LogReader(out / "commands.asc") if m.arbitration_id == 0x200]
    assert len(commands) == len(live.records)
    again = tmp_path / "replay"  # `safeacc replay LOG` is the same, with the plot
    assert main(["replay", str(path), "--out", str(again)]) == 0
    assert json.loads((again / "report.json").read_text()) == report
    # bit for bit after the ASC header's date line (the log's own channel, not the
    # internal bus's random name, whose digits once leaked into the channel column)
    first, second = ((d / "commands.asc").read_bytes().split(b"\n", 1)[1] for d in (out, again))
    assert first == second
    assert (again / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("name", "text", "needle"),
    [
        ("drive.xyz", "x", "unknown log format '.xyz'"),
        ("empty.asc", "", "holds no frame"),
        ("broken.log", "(0.0) vcan0 12#zz\n", "damaged or truncated"),
    ],
)
def test_bad_logs_give_one_line(tmp_path, capsys, name: str, text: str, needle: str) -> None:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ShadowError, match=needle) as info:
        shadow(path, CONFIG)
    assert "\n" not in str(info.value)
    assert main(["monitor", "--shadow", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
    assert not (tmp_path / "o").exists()
    assert fast_entry(["--shadow", str(path), "--out", str(tmp_path / "o")]) == 2
    assert needle in capsys.readouterr().err
    assert main(["replay", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("safeacc replay: error:") and needle in err[0]
    assert not (tmp_path / "o").exists()


def test_the_fast_entry_point_does_not_load_the_other_commands(tmp_path, capsys) -> None:
    """``python -m safeacc.monitor``: the monitor's flags without ``safeacc``'s parser
    (which imports every command, the falsifier among them)."""
    import subprocess
    import sys

    code = ("import sys, safeacc.monitor.__main__; "
            "print(sorted(m for m in sys.modules if m.startswith('safeacc.cli.')))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=REPO_ROOT).stdout  # fmt: skip
    assert out.strip() == (
        "['safeacc.cli.choices', 'safeacc.cli.common', 'safeacc.cli.monitor', 'safeacc.cli.replay']"
    )
    assert fast_entry(["--shadow", str(tmp_path / "none.asc")]) == 2
    assert "no such log" in capsys.readouterr().err


def test_bus_sim_records_a_log_that_shadow_mode_replays(tmp_path, capsys) -> None:
    path = tmp_path / "cli.log"
    args = ["bus-sim", "--interface", "virtual", "--channel", channel(), "--with-monitor",
            "--scenario", "sudden-brake", "--amplitude", "12", "--period", "8",
            "--brake-rate", "12", "--duration", "6", "--record", str(path), "--json",
            "--log-level", "WARNING"]  # fmt: skip
    assert main(args) == 0
    live = json.loads(capsys.readouterr().out)
    out = tmp_path / "replay"
    assert main(["monitor", "--shadow", str(path), "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["periods"] == live["bus"]["periods"] == 60
    assert report["rejected"] == {} and report["fault_mode_periods"] == 0


def test_a_driven_acc_records_and_replays_with_acc(tmp_path, capsys) -> None:
    """Issue 14 from the CLI: bus-sim with a scripted driver (engage, set speed +, a
    brake-pedal cancel, resume) against the monitor's ACC, recorded; ``safeacc monitor
    --shadow LOG --acc`` replays it to the same SpeedCommands and the same ACC counters,
    and the replayed AccStatus is one frame per period."""
    path = tmp_path / "acc.asc"
    drive = "0:main_on 0.5:set 1:speed_up 3:brake:0.5:-2 5:resume"
    args = ["bus-sim", "--interface", "virtual", "--channel", channel(), "--with-monitor",
            "--scenario", "sinusoid", "--amplitude", "2", "--period", "20", "--duration", "8",
            "--driver", drive, "--record", str(path), "--json",
            "--log-level", "WARNING"]  # fmt: skip
    assert main(args) == 0
    live = json.loads(capsys.readouterr().out)
    acc = live["acc"]
    assert acc["engagements"] == 2 and acc["stale_periods"] == 0  # set, then resume
    assert acc["states"]["STANDBY"] > 0 and acc["states"].get("FOLLOW", 0) > 0
    assert live["collided"] is False
    out = tmp_path / "replay"
    assert main(["monitor", "--shadow", str(path), "--out", str(out), "--acc"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["periods"] == live["bus"]["periods"] == 80
    assert report["acc"] == acc
    codec = Codec()
    recorded_commands = [codec.decode(m) for m in can.LogReader(path)
                         if m.arbitration_id == 0x200]  # fmt: skip
    replayed = [codec.decode(m) for m in can.LogReader(out / "commands.asc")
                if m.arbitration_id == 0x200]  # fmt: skip
    assert [c["AccelRequest"] for c in replayed] == [c["AccelRequest"] for c in recorded_commands]
    status = database().get_message_by_name("AccStatus").frame_id
    assert sum(m.arbitration_id == status for m in can.LogReader(out / "commands.asc")) == 80
    bad = main(["bus-sim", "--interface", "virtual", "--with-monitor", "--driver", "0:honk"])
    assert bad == 2 and "honk" in capsys.readouterr().err


EXAMPLE = REPO_ROOT / "examples" / "monitor-sudden-brake.asc"
"""The shipped example: :data:`DRIVE` with a stray LeadObject in periods 60..70 and three
corrupted ones in 90..92, recorded from bus-sim and the monitor in lock-step
(``python -m tests.monitor.test_shadow`` writes it again)."""


def test_the_shipped_example_log_replays_to_its_own_commands() -> None:
    """The example holds the recorded monitor's SpeedCommands too: the shadow run gives
    the same ones, bit for bit."""
    codec = Codec()
    recorded_commands = [codec.decode(m) for m in can.LogReader(EXAMPLE)
                         if m.arbitration_id == 0x200]  # fmt: skip
    replay = shadow(EXAMPLE, CONFIG)
    assert len(recorded_commands) == replay.periods == 120
    for rec, got in zip(recorded_commands, replay.records, strict=True):
        assert (rec["Mode"], rec["TargetSpeed"], rec["AccelRequest"]) == (
            got.mode, got.target_speed, got.accel_request,
        )  # fmt: skip
    assert replay.stats.rejected == {"COUNTER_SKIPPED": 11, "CRC_MISMATCH": 3, "UNCONFIRMED": 1}


if __name__ == "__main__":
    recorded(EXAMPLE, [F.parse("stray-lead:60:70"), F.parse("corrupt-crc:90:92")])
