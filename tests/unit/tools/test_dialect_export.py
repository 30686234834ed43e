"""The published dialect in other people's tools: ``rocketalign dialect --xml`` exports the XML
with its includes; pymavlink's mavgen makes a Python module and C headers of it, and both decode
the ROCKETALIGN_* messages of a real gateway tlog exactly as our own decoder does."""

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rocketalign.gateway.logs.logdump import TlogMessages
from rocketalign.gateway.logs.tlog import iter_frames
from rocketalign.tools.cli.main import main

C_PROGRAM = r"""
#include <stdio.h>
#include "rocketalign/mavlink.h"
int main(void) {
    mavlink_message_t msg; mavlink_status_t st; int c;
    while ((c = getchar()) != EOF) {
        if (mavlink_parse_char(MAVLINK_COMM_0, (uint8_t)c, &msg, &st)
                && msg.msgid == MAVLINK_MSG_ID_ROCKETALIGN_DRIFT_ESTIMATE) {
            mavlink_rocketalign_drift_estimate_t d;
            mavlink_msg_rocketalign_drift_estimate_decode(&msg, &d);
            printf("%llu %.9g %.9g %.9g %u\n", (unsigned long long)d.time_usec, d.gyro_drift[0], d.gyro_drift[1],
                   d.gyro_drift[2], d.phase);
        }
    }
    return 0;
}
"""


def ours(tlog):
    return [m for _, m in TlogMessages(tlog) if m.get_type() == "ROCKETALIGN_DRIFT_ESTIMATE"]


def mavgen(xml, lang, out):
    res = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavgen", "--lang", lang, "--wire-protocol", "2.0",
                          "--output", str(out), str(xml)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = tmp_path_factory.mktemp("dialect") / "xml"
    assert main(["dialect", "--xml", str(d)]) == 0
    return d


def test_export_has_the_includes(exported):
    names = {p.name for p in exported.iterdir()}
    assert {"rocketalign.xml", "common.xml", "minimal.xml"} <= names


def test_mavgen_python_module_decodes_our_tlog(exported, gateway_tlog, tmp_path):
    out = tmp_path / "rocketalign_dialect.py"
    mavgen(exported / "rocketalign.xml", "Python3", out)
    spec = importlib.util.spec_from_file_location("rocketalign_dialect_test", out)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mav = mod.MAVLink(None)
    theirs = []
    for _, frame in iter_frames(gateway_tlog):
        for m in mav.parse_buffer(frame) or []:
            if m.get_type() == "ROCKETALIGN_DRIFT_ESTIMATE":
                theirs.append(m)
    mine = ours(gateway_tlog)
    assert mine and len(theirs) == len(mine)
    for a, b in zip(theirs, mine):
        assert a.time_usec == b.time_usec and a.phase == b.phase
        np.testing.assert_array_equal(a.gyro_drift + a.accel_bias_sigma, b.gyro_drift + b.accel_bias_sigma)


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler (cc) on this machine")
def test_mavgen_c_headers_decode_our_tlog(exported, gateway_tlog, tmp_path):
    inc = tmp_path / "include"
    mavgen(exported / "rocketalign.xml", "C", inc)
    src = tmp_path / "dump.c"
    src.write_text(C_PROGRAM)
    exe = tmp_path / "dump"
    res = subprocess.run(["cc", "-O1", "-w", f"-I{inc}", str(src), "-o", str(exe)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    stream = b"".join(frame for _, frame in iter_frames(gateway_tlog))
    res = subprocess.run([str(exe)], input=stream, capture_output=True, timeout=60)
    assert res.returncode == 0
    rows = [ln.split() for ln in res.stdout.decode().splitlines()]
    mine = ours(gateway_tlog)
    assert mine and len(rows) == len(mine)
    for r, m in zip(rows, mine):
        assert int(r[0]) == m.time_usec and int(r[4]) == m.phase
        np.testing.assert_allclose([float(x) for x in r[1:4]], m.gyro_drift, rtol=1e-7, atol=0)  # NaN == NaN here
