"""The monitor's state model (gateway/mavlink_monitor.py), its terminal plots and view, and
``rocketalign plot`` - on the tlog of a real gateway run and on hand-made messages."""

import math

import numpy as np
import pytest
from rich.console import Console

from rocketalign.gateway.mavlink import dialect
from rocketalign.gateway.mavlink.client import MavlinkClient
from rocketalign.gateway.mavlink.monitor import ARCSEC, AlignmentMonitor, monitor_from_tlog
from rocketalign.gateway.logs.tlog import TlogWriter
from rocketalign.tools.cli.main import main
from rocketalign.tools.monitor.view import build_view
from rocketalign.tools.monitor.textplot import render_lines

ml = dialect.load()
NAN3 = [float("nan")] * 3


def packed(msg, sysid=1, compid=1):
    """A message as a receiver gets it (source ids set by packing and decoding)."""
    mav = ml.MAVLink(None, sysid, compid)
    return mav.parse_char(msg.pack(mav))


def align_status(t_s, elapsed, restarts, phase=3, sigma=(2e-5, 2e-5, 3e-3), **kw):
    return packed(ml.MAVLink_rocketalign_align_status_message(
        int(t_s * 1e6), elapsed, min(elapsed / 900, 1.0), list(sigma), phase, 3, restarts, 100, 100, 0, 0, 0, 0, 0, 0, 0, 0),
        **kw)


def test_state_from_a_gateway_tlog(gateway_tlog):
    mon = monitor_from_tlog(gateway_tlog)
    assert mon.phase == "fine" and mon.runs == 1
    assert mon.state_name() == "CALIBRATING"  # the vehicle's heartbeat, not the one towards the IMU link
    a = mon.attitude_deg()
    assert abs(a["heading"] - 330.0) < 1.0 and abs(a["roll"]) < 0.5 and a["sigma_heading_asec"] > 0
    assert mon.health() == {"gyro": True, "accel": True, "ahrs": True}
    assert {"IMU_FRESH", "ATTITUDE_VALID"} <= set(mon.flags())
    assert list(mon.inputs) == [0] and mon.inputs[0][0].imu_compid == 200
    assert any(text == "align phase: fine" for _, _, text in mon.texts)
    d = mon.series_since_start()
    ts, s = d["sigma"]
    fine = np.isfinite(s["heading_amin"])
    h = s["heading_amin"][fine]
    # heading σ never rises (flat while the raw loci hold more data than the prefiltered ones)
    assert fine.sum() >= 2 and np.all(np.diff(h) <= 1e-4 * h[:-1])
    tg, g = d["gyro_drift"]
    assert len(tg) >= 2 and np.all(g["sx"] > 0) and np.all(np.abs(g["x"]) < 0.1)
    te, e = d["euler"]
    assert len(te) > 20 and np.all(np.diff(te) >= 0.199)  # thinned to 5 Hz of sensor time
    assert te[0] >= 0 and te[-1] <= d["progress"][0][-1] + 5.0


def test_restarts_start_a_new_alignment_and_other_systems_are_ignored():
    mon = AlignmentMonitor()
    for k in range(5):
        mon.feed(align_status(100.0 + k, 10.0 + k, 0), float(k))
    assert mon.runs == 1 and mon.run_start == pytest.approx(90.0) and len(mon.sigma) == 5
    assert mon.sigma.arrays()[1]["heading_amin"][-1] == pytest.approx(3e-3 / ARCSEC / 60.0)
    mon.feed(align_status(105.0, 0.0, 1, phase=1, sigma=NAN3), 5.0)  # restarted: a new run, plots cleared
    assert mon.runs == 2 and mon.run_start == pytest.approx(105.0) and len(mon.sigma) == 1
    mon.feed(align_status(20.0, 0.5, 1, phase=1, sigma=NAN3), 6.0)  # sensor clock reset, same counter
    assert mon.runs == 3 and mon.run_start == pytest.approx(19.5)
    mon.feed(align_status(21.0, 1.5, 1, sysid=2), 7.0)  # another vehicle: counted, not shown
    assert mon.others == 1 and mon.align.time_usec == 20_000_000
    assert mon.rate_hz(6.0) == 2.0 and mon.rate_hz(60.0) == 0.0  # a silent link shows 0 msg/s, not the last rate


def test_attitude_time_follows_the_imu_clock_across_the_ms_wrap():
    mon = AlignmentMonitor()
    t0 = 2 ** 32 / 1000.0 - 0.1  # time_boot_ms is about to wrap (an IMU stamping a long uptime)
    mon.feed(align_status(t0, 50.0, 0), 0.0)
    for k in range(4):
        t = t0 + 0.2 * k
        mon.feed(packed(ml.MAVLink_attitude_message(int(round(t * 1000)) % 2 ** 32, 0.001, 0.002, -0.5, 0, 0, 0)), 0.0)
    te, e = mon.euler.arrays()
    np.testing.assert_allclose(te, t0 + 0.2 * np.arange(4), atol=1e-3)
    assert e["heading_deg"][-1] == pytest.approx(math.degrees(-0.5) % 360.0)


def test_text_plot_geometry():
    x = np.linspace(0, 10, 50)
    lines = render_lines([("up", x, x, "red"), ("bad", [1.0, np.nan], [np.nan, 2.0], "blue")], 60, 10)
    assert len(lines) == 10 and all(len(ln.plain) <= 60 for ln in lines)
    plot = [ln.plain[9:] for ln in lines[:-1]]
    assert plot[0].rstrip()[-1] != " " and plot[-1][0] != " "  # rises from bottom left to top right
    assert plot[0][0] == " " and plot[-1][-1] == " "
    assert lines[0].plain.startswith("      10") and "up" in lines[-1].plain
    log = render_lines([("σ", x, 10.0 ** -x, "c")], 40, 6, log=True)
    assert log[0].plain.lstrip().startswith("1") and "1.0e-10" in log[-2].plain
    empty = render_lines([("none", [], [], "c")], 40, 5)
    assert "(no data yet)" in empty[0].plain and len(empty) == 5


@pytest.mark.parametrize("size", [(80, 24), (200, 60)])
def test_view_renders_at_any_terminal_size(gateway_tlog, size):
    mon = monitor_from_tlog(gateway_tlog)
    client = MavlinkClient("udpin:127.0.0.1:0")
    try:
        con = Console(width=size[0], height=size[1], force_terminal=True, color_system=None)
        with con.capture() as cap:
            con.print(build_view(mon, client, client.address, 0.0, 10.0, size[1]), height=size[1])
    finally:
        client.close()
    text = cap.get()
    assert "phase FINE" in text and "attitude" in text and "STATUSTEXT" in text
    assert max(len(ln) for ln in text.splitlines()) <= size[0]


def test_plot_command_writes_the_png(gateway_tlog, tmp_path, capsys):
    out = tmp_path / "run.png"
    assert main(["plot", str(gateway_tlog), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20000
    assert "phase fine" in capsys.readouterr().out
    # a log without any alignment messages of the vehicle: a clear error, no empty figure
    bare = tmp_path / "imu.tlog"
    w = TlogWriter(bare)
    w.write(ml.MAVLink(None, 1, 200).heartbeat_encode(0, 8, 0, 0, 4).pack(ml.MAVLink(None, 1, 200)), 1.7e9)
    w.close()
    assert main(["plot", str(bare), "--out", str(tmp_path / "x.png")]) == 2
    assert "no alignment messages" in capsys.readouterr().err


def test_restart_key_confirmed_retransmitted_until_acked():
    import socket

    from rocketalign.tools.cli.cmd_monitor import RestartCommand

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    client = MavlinkClient(f"udpout:127.0.0.1:{rx.getsockname()[1]}", 255, 191)
    mon = AlignmentMonitor()
    try:
        r = RestartCommand(client, mon)
        r.key(100.0)
        assert "press r again" in r.status(100.0)
        r.key(104.0)  # too late: armed again instead of sent
        assert r.sent_at is None and "press r again" in r.status(104.0)
        r.key(105.0)
        for t in (105.5, 106.1, 107.2, 108.3, 109.4):  # no ACK: resent after 1 s, three times in all
            r.service(t)
        parser = ml.MAVLink(None)
        sent = []
        while len(sent) < 3:
            sent += [m for m in parser.parse_buffer(rx.recv(2048)) or [] if m.get_type() == "COMMAND_LONG"]
        assert [(m.command, m.confirmation, m.target_system, m.target_component) for m in sent] == \
            [(ml.MAV_CMD_PREFLIGHT_CALIBRATION, k, 1, 1) for k in range(3)]
        assert "no answer" in r.status(109.5)
        mon.feed(packed(ml.MAVLink_command_ack_message(ml.MAV_CMD_PREFLIGHT_CALIBRATION, ml.MAV_RESULT_ACCEPTED, 0, 0,
                                                       255, 191)), r.sent_wall + 0.5)
        assert r.status(110.0) == "restart: ACCEPTED"
    finally:
        client.close()
        rx.close()


def test_hostile_values_are_shown_not_fatal():
    """NaN, inf and extreme values in every message the monitor reads: it keeps its state, the view
    draws (as "—" or "nan"), nothing raises."""
    inf, nan = float("inf"), float("nan")
    mon = AlignmentMonitor()
    msgs = [
        ml.MAVLink_rocketalign_align_status_message(2 ** 64 - 1, nan, inf, [inf, -inf, nan], 200, 0xFFFF, 0xFFFF,
                                                    *([2 ** 32 - 1] * 7), 0xFFFF, 0xFFFF, 2 ** 32 - 1),
        ml.MAVLink_rocketalign_align_status_message(5, -inf, -1.0, [1e38, -1e38, 0.0], 3, 0, 3, *([0] * 7), 0, 0, 0),
        ml.MAVLink_attitude_message(2 ** 32 - 1, nan, inf, -inf, nan, nan, nan),
        ml.MAVLink_rocketalign_drift_estimate_message(0, [inf, nan, 1e38], [-1.0, 0.0, nan], [nan] * 3, [inf] * 3, 99),
        ml.MAVLink_rocketalign_input_status_message(255, 7, 0, 0, 0, 2 ** 32 - 1, nan, *([2 ** 32 - 1] * 10)),
        ml.MAVLink_sys_status_message(0xFFFFFFFF, 0, 0, 0xFFFF, 0, 0, 0, 0, 0, 0, 0, 0, 0),
        ml.MAVLink_heartbeat_message(9, 0, 0xFF, 0xFFFFFFFF, 0xFF, 3),
    ]
    msgs += [ml.MAVLink_statustext_message(6, b"x" * 50, k, 0) for k in range(1, 100)]  # chunked texts that never end
    msgs.append(ml.MAVLink_statustext_message(9, b"\xff\xfe[bold]not markup[/bold]", 0, 0))
    for k, m in enumerate(msgs):
        mon.feed(packed(m), float(k))
    assert mon.phase == "fine" and len(mon._texts._chunks) <= mon._texts.MAX_OPEN
    assert mon.texts[-1][2].endswith("[bold]not markup[/bold]")
    client = MavlinkClient("udpin:127.0.0.1:0")
    try:
        con = Console(width=100, height=30, force_terminal=True, color_system=None)
        with con.capture() as cap:
            con.print(build_view(mon, client, client.address, 0.0, 10.0, 30), height=30)
    finally:
        client.close()
    text = cap.get()
    assert "[bold]not markup[/bold]" in text and "phase FINE" in text
