"""kill -9 of the gateway (loopback only, bounded in count and time):

* a signed command captured while it was accepted is rejected after the restart, even when the
  kill came right after its ACK (its signing timestamp is on disk before it is acted on);
* the tlog loses nothing the gateway did (1 kHz IMU in): the issue asked for at most 100 ms.
"""

import signal
import time

from rocketalign.gateway.logs.tlog import iter_frames
from rocketalign.gateway.mavlink import dialect, signing as sg
from rocketalign.gateway.mavlink.client import MavlinkClient
from rocketalign.tools.harness import GatewayProcess, spawn_sim_imu, stop_process

ml = dialect.load()


def signed_client(gw, key, tmp_path):
    c = MavlinkClient(f"udpout:127.0.0.1:{gw.port('gcs')}", signing=sg.Signing(key, tmp_path / "gcs-state.json"))
    c.heartbeat()
    assert c.wait_for("HEARTBEAT", 10) is not None
    return c


def test_signed_command_replayed_after_kill9_is_rejected(tmp_path, signed_gateway):
    gw = signed_gateway()
    cl = signed_client(gw, signed_gateway.key, tmp_path)
    try:
        # SET_MESSAGE_INTERVAL(HEARTBEAT, -1): stops the heartbeat, a command worth replaying
        raw = cl.packer.pack(cl.mav.command_long_encode(1, 1, ml.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                        ml.MAVLINK_MSG_ID_HEARTBEAT, -1, 0, 0, 0, 0, 0))
        cl.send_raw(raw)
        ack = cl.wait_for(lambda m: m.get_type() == "COMMAND_ACK", 3)
        gw.proc.send_signal(signal.SIGKILL)  # at once after the ACK: no time for a periodic save
        assert ack is not None and ack.result == ml.MAV_RESULT_ACCEPTED
        gw.proc.wait(5)
    finally:
        gw.stop()
        cl.close()
    gw = signed_gateway()
    cl = signed_client(gw, signed_gateway.key, tmp_path)
    try:
        cl.send_raw(raw)  # the captured frame, byte for byte
        assert cl.wait_for(lambda m: m.get_type() == "COMMAND_ACK", 1.5) is None
        n0 = cl.counts["HEARTBEAT"]
        cl.run_for(2.2)
        assert cl.counts["HEARTBEAT"] - n0 >= 2  # still beating
    finally:
        gw.stop()
        cl.close()
    s = gw.summary()
    assert s["gcs"][0]["replayed"] == 1 and s["vehicle"]["commands"] == 0


def test_tlog_loses_at_most_100_ms_at_kill9(tmp_path):
    """Every frame a ground station received from the gateway before the kill is in its tlog
    (each is logged before it is sent, and a record is with the kernel as soon as it is
    written). Measured on what the gateway did, as a ground station received it, so that a
    gateway that was merely descheduled on a busy machine does not count as log loss."""
    tlog = tmp_path / "run.tlog"
    gw = GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--gcs", "udpin:127.0.0.1:0", "--tlog", tlog, "--quiet"], tmp_path)
    sim = spawn_sim_imu(f"udpout:127.0.0.1:{gw.port()}", "--speed", 10, "--duration", 60)  # 1 kHz
    cl = MavlinkClient(f"udpout:127.0.0.1:{gw.port('gcs')}")
    got = []  # (receive time, frame bytes) of what the gateway sent
    cl.on_message = lambda m, now: got.append((now, bytes(m.get_msgbuf())))
    try:
        cl.heartbeat()
        assert cl.wait_for("ATTITUDE_QUATERNION", 15) is not None
        cl.run_for(1.0)
        t_kill = time.monotonic()
        gw.proc.send_signal(signal.SIGKILL)
        gw.proc.wait(5)
    finally:
        stop_process(sim)
        gw.stop()
        cl.close()
    logged = {frame for _, frame in iter_frames(tlog)}
    due = [f for t, f in got if t <= t_kill]
    assert len(due) > 40
    missing = [f for f in due if f not in logged]
    last = max((t for t, f in got if f in logged), default=t_kill - 99)
    assert not missing, (f"{len(missing)} of {len(due)} frames received before the kill are not in the tlog "
                         f"(the last logged one arrived {t_kill - last:.3f} s before it)")
    imu = [f for f in logged if f[7] == ml.MAVLINK_MSG_ID_HIGHRES_IMU]
    assert len(imu) > 500  # the input is logged too


def test_sigusr1_prints_the_stacks_and_the_gateway_goes_on():
    """`kill -USR1 PID` is the pad console's (and the CI lane's) way to see where a gateway that
    does not answer waits: every thread's stack on stderr, and the process keeps running."""
    with GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--gcs", "udpout:127.0.0.1:9", "--quiet"]) as gw:
        gw.proc.send_signal(signal.SIGUSR1)
        time.sleep(1.0)
        assert gw.alive()
        gw.stop()
        err = gw.proc.stderr.read().decode(errors="replace")
    assert "most recent call first" in err and "loop.py" in err, err[-2000:]
    assert gw.proc.returncode == 0
