"""A short run of the decoder fuzz (the benchmark runs it for a million inputs): hostile bytes
and hostile field values through every input path of a real Gateway never raise, never leave
a parser stuck, and never make counters go backwards."""

from hypothesis import HealthCheck, given, settings, strategies as st

from rocketalign.tools.bench.fuzz import fuzz_gateway, fuzz_input


@settings(max_examples=400, deadline=None, database=None, suppress_health_check=list(HealthCheck))
@given(st.binary(min_size=1, max_size=600))
def test_fuzz_every_input_path(data):
    fuzz_input(data)


def test_fuzz_gateway_is_real_and_still_works():
    gw = fuzz_gateway()
    fuzz_input(b"\x02" + b"\x00" * 40)  # a PARAM_SET with an empty name through the GCS path
    assert gw.vehicle.counters["param_sets"] >= 1
    assert gw.inputs.sources[0].decoder_counters["accepted"] > 0


def test_regression_huge_message_interval():
    """Found by the fuzzer: an interval beyond int32 µs was accepted and then could not be
    encoded in MESSAGE_INTERVAL. It is denied now, and a reply is always encodable."""
    gw = fuzz_gateway()
    ml, mav = gw.ml, gw.packer.mav
    before = gw.schedule.interval_s(ml.MAVLINK_MSG_ID_HEARTBEAT)
    for iv in (1e12, 3e9, float("inf")):
        frame = mav.command_long_encode(1, 1, ml.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, iv, 0, 0, 0, 0, 0).pack(mav)
        gw.ingest_gcs(0, "regression", bytes(frame), True)
    assert gw.schedule.interval_s(ml.MAVLINK_MSG_ID_HEARTBEAT) == before
    frame = mav.command_long_encode(1, 1, ml.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav)
    gw.ingest_gcs(0, "regression", bytes(frame), True)
    assert gw.vehicle.counters["handler_errors"] == 0
