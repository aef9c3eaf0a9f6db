"""uav-ctl's PX4 path, in CI: the companion flies `uav-sitl --firmware px4 --stock-params` as it flew the
real PX4 SITL 752ecd3d (tests/bridge/test_real_autopilots.py, opt-in; docs/real-autopilots.md): it finds
no UAV_* parameters, so it takes the vehicle for stock PX4 (its px4 dialect: attitude setpoints, the
autopilot closes the attitude loop), and flies the figure eight with r3f2-irl-ff on the SIH airframe
file, 30 s, with an estimator's errors (ekf-typical). The real flight's RMS after 10 s was 0.087-0.097 m;
ours must be within 20 % of that range, and a lockstep flight repeats to the last digit."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from tests.sitl_pair import BIN, fly_against_sitl, udp_link

VEHICLE = Path(__file__).resolve().parents[2] / "sitl_sim" / "vehicles" / "px4_sih_quadx.toml"
REAL_RMS = (0.087, 0.097)  # [m] after 10 s on real PX4 SITL (docs/real-autopilots.md)


def _flight(tmp_path: Path, name: str) -> tuple[dict, str]:
    link, connect = udp_link()
    out = tmp_path / f"{name}.json"
    ctl = fly_against_sitl(["--firmware", "px4", "--stock-params", "--vehicle", str(VEHICLE), "--sensors", "ekf-typical",
                            "--scenario", "calm", "--lockstep", "--duration", "45", *link, "--quiet"],
                           # the paper's learner, as the real PX4 was flown (docs/real-autopilots.md)
                           ["--connect", connect, "--duration", "30", "--controller", "r3f2-irl-ff", "--learner", "paper",
                            "--vehicle", str(VEHICLE), "--no-zenoh", "--json", str(out)])
    return json.loads(out.read_text()), ctl.stderr


def test_uav_ctl_flies_the_stock_px4_personality_as_it_flew_real_px4(tmp_path):
    a, log = _flight(tmp_path, "a")
    assert a["dialect"] == "px4" and "autopilot closes the attitude loop" in log, log[-2000:]
    lo, hi = 0.8 * REAL_RMS[0], 1.2 * REAL_RMS[1]
    assert lo <= a["rms_pos_after_10s"] <= hi, (a["rms_pos_after_10s"], (lo, hi))
    b, _ = _flight(tmp_path, "b")
    for k in ("ticks", "J1", "J2", "rms_pos_after_10s", "max_pos", "rms_yaw"):
        assert a[k] == b[k], k  # lockstep, seeded estimator errors: the same flight to the last digit


def test_stock_params_are_for_px4_only():
    res = subprocess.run([str(BIN / "uav-sitl"), "--firmware", "ardupilot", "--stock-params", "--duration", "1"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode != 0 and "--stock-params is for --firmware px4" in res.stderr, res.stderr


def test_a_stream_asked_for_the_log_alone_arrives_in_the_log_at_its_rate(tmp_path):
    """--log-stream NAME:HZ: the vehicle is asked for NAME at HZ (SET_MESSAGE_INTERVAL, acknowledged), its
    messages land in the log at that rate on the vehicle's own clock, and the flight is the flight without it."""
    from bridge.mcap_log import read_log

    def fly(name: str, *extra: str) -> dict:
        link, connect = udp_link()
        out, log = tmp_path / f"{name}.json", tmp_path / f"{name}.mcap"
        fly_against_sitl(["--firmware", "px4", "--stock-params", "--vehicle", str(VEHICLE), "--scenario", "calm",
                          "--lockstep", "--duration", "20", *link, "--quiet"],
                         ["--connect", connect, "--duration", "8", "--controller", "r3f2-irl-ff", "--learner", "paper",
                          "--vehicle", str(VEHICLE), "--no-zenoh", "--json", str(out), "--log", str(log), *extra])
        return json.loads(out.read_text()) | {"log": log}

    plain, asked = fly("plain"), fly("asked", "--log-stream", "attitude_quaternion:25")
    got = asked["log_streams"]["ATTITUDE_QUATERNION"]
    assert got["set_message_interval"] == "accepted" and got["asked_hz"] == 25.0, got
    with read_log(asked["log"]) as reader:
        stamps = [json.loads(m.data)["time_boot_ms"]
                  for _, _, m in reader.iter_messages(topics=["/mavlink/in/ATTITUDE_QUATERNION"])]
    # the personality sends it at 50 Hz unasked (PX4's default); asked, 25 Hz on the vehicle's clock
    late = [b - a for a, b in zip(stamps, stamps[1:]) if a > 2000]
    assert len(late) > 100 and sorted(late)[len(late) // 2] == 40, sorted(late)[len(late) // 2]
    assert got["received"] >= len(stamps) - 5  # counted as they came (a few before the log began)
    assert plain["log_streams"] == {}
    for k in ("ticks", "J1", "J2", "rms_pos", "max_pos"):
        assert asked[k] == plain[k], k  # lockstep: for the log alone, the flight is the same to the last digit


def test_a_log_stream_that_is_no_message_or_has_no_log_is_refused(tmp_path):
    for extra, said in ((["--log-stream", "NO_SUCH_MESSAGE", "--log", str(tmp_path / "x.mcap")], "not a MAVLink message"),
                        (["--log-stream", "ATTITUDE", "--log", str(tmp_path / "x.mcap")], "asked for already"),
                        (["--log-stream", "HIL_STATE_QUATERNION:fast", "--log", str(tmp_path / "x.mcap")], "number of Hz"),
                        (["--log-stream", "HIL_STATE_QUATERNION"], "give --log")):
        res = subprocess.run([str(BIN / "uav-ctl"), "--connect", "udpin:127.0.0.1:9", "--no-zenoh", *extra],
                             capture_output=True, text=True, timeout=60)
        assert res.returncode == 2 and said in res.stderr, (extra, res.stderr)
