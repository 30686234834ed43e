"""What every CAN frame decoder shares (ours, DroneCAN's): python-can Messages in, counted
unknown identifiers, events out."""

from __future__ import annotations

DECODER_COUNTER_NAMES = (
    "frames_in", "frames_used", "unknown_ids", "foreign_imu", "other_format", "bad_length", "crc_errors",
    "bad_counter", "remote_frames", "error_frames", "duplicate_frames", "reordered_frames", "late_frames",
    "samples_out", "samples_missing", "frames_missing", "incomplete_samples", "saturated_samples",
    "sensor_fault_samples", "no_data_fields", "counter_resyncs", "interval_changes",
)


class FrameDecoderBase:
    """What the frame decoders (ours, DroneCAN's) share: python-can Messages in, counted
    unknown identifiers, events out."""

    counters: dict
    unknown_id_counts: dict
    events: list

    def feed_message(self, msg) -> None:
        """A python-can Message (from a bus or a log)."""
        if msg.is_error_frame:
            self.counters["error_frames"] += 1
            return
        if msg.is_remote_frame:
            self.counters["remote_frames"] += 1
            return
        self.feed(msg.arbitration_id, msg.data, msg.is_extended_id)

    def feed(self, arbitration_id: int, data, is_extended: bool = False) -> None:
        raise NotImplementedError

    def _unknown(self, arbitration_id: int, is_extended: bool) -> None:
        self.counters["unknown_ids"] += 1
        key = f"{arbitration_id:08X}x" if is_extended else f"{arbitration_id:03X}"
        if key in self.unknown_id_counts or len(self.unknown_id_counts) < 64:
            self.unknown_id_counts[key] = self.unknown_id_counts.get(key, 0) + 1

    def drain_events(self) -> list:
        ev, self.events = self.events, []
        return ev
