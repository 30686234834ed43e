"""IMU CSV edges: a header-only file and an all-NaN file say what is wrong (no numpy warning,
no message about alignment durations); writing replaces the file in one step; a result JSON
with unknown values is written with nulls."""

import json
import os
import warnings

import numpy as np
import pytest

from rocketalign.gateway.logs import csvlog
from rocketalign.gateway.logs.csvlog import CsvFormatError, read_imu_csv, write_imu_csv
from rocketalign.tools.cli.main import main
from rocketalign.tools.cli.common import write_json


def test_header_only_says_so_without_a_warning(tmp_path):
    p = tmp_path / "h.csv"
    p.write_text(csvlog.HEADER + "\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(CsvFormatError, match="only a header"):
            read_imu_csv(p)


def test_all_nan_says_there_is_no_valid_data(tmp_path, capsys):
    p = tmp_path / "n.csv"
    p.write_text(csvlog.HEADER + "\n" + "nan,nan,nan,nan,nan,nan,nan\n" * 3 + "1,inf,0,0,0,0,9.8\n")
    assert main(["align", str(p)]) == 2
    err = capsys.readouterr().err
    assert "no valid samples" in err and "coarse_duration_s" not in err and err.count("\n") == 1


def test_write_is_atomic(tmp_path, monkeypatch):
    p = tmp_path / "run.csv"
    write_imu_csv(p, np.arange(3.0), np.zeros((3, 3)), np.ones((3, 3)))
    before = p.read_bytes()

    def dies_half_way(f, data, **kw):
        f.write(b"0.5,1,2")  # half a row, then the process is gone
        raise KeyboardInterrupt

    monkeypatch.setattr(csvlog.np, "savetxt", dies_half_way)
    with pytest.raises(KeyboardInterrupt):
        write_imu_csv(p, np.arange(5.0), np.zeros((5, 3)), np.ones((5, 3)))
    assert p.read_bytes() == before and os.listdir(tmp_path) == ["run.csv"]


def test_json_with_unknowns_is_written_with_nulls(tmp_path):
    out = tmp_path / "o.json"
    write_json({"a": float("nan"), "b": [1.0, float("inf")], "c": np.float64("nan"), "d": np.int64(3)}, out)
    assert json.loads(out.read_text()) == {"a": None, "b": [1.0, None], "c": None, "d": 3}
