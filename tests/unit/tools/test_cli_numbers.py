"""Numbers on the command line are checked by argparse: NaN, inf, negative durations and
probabilities outside [0, 1] are refused with exit status 2 before anything runs."""

import pytest

from rocketalign.tools.cli import main

BAD = [
    ["sim-imu", "--mavlink", "udpout:127.0.0.1:9", "--speed", "nan"],
    ["sim-imu", "--mavlink", "udpout:127.0.0.1:9", "--drop", "2"],
    ["sim-imu", "--mavlink", "udpout:127.0.0.1:9", "--nan", "-0.1"],
    ["sim-imu", "--mavlink", "udpout:127.0.0.1:9", "--pause", "inf"],
    ["sim", "--duration", "-5", "--out", "x.csv"],
    ["sim", "--rate", "0", "--out", "x.csv"],
    ["gateway", "--duration", "-5"],
    ["replay", "x.tlog", "--speed", "inf"],
    ["replay", "x.tlog", "--lat", "nan"],
    ["align", "x.csv", "--duration", "0"],
    ["demo", "--speed", "0"],
]


@pytest.mark.parametrize("argv", BAD, ids=[" ".join(a[:1] + a[-2:]) for a in BAD])
def test_bad_number_exits_2(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "error: argument" in err and "Traceback" not in err
