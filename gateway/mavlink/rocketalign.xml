<?xml version="1.0"?>
<!--
  rocketalign MAVLink dialect: common.xml plus the alignment gateway's own messages.

  Message ids 50100-50999 are unused by the published dialects. The Python module is generated
  from this file with pymavlink's mavgen at first use (rocketalign.gateway.dialect) and cached
  outside the repository; it is never edited or committed.

  Axes on the wire are MAVLink's: IMU body frame FRD (x forward, y right, z down), local frame NED.
  time_usec is the IMU's own clock (HIGHRES_IMU.time_usec of the sample the estimate refers to).
-->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>50</dialect>
  <enums>
    <enum name="ROCKETALIGN_PHASE">
      <description>Phase of the swaying-base alignment.</description>
      <entry value="0" name="ROCKETALIGN_PHASE_WAITING">
        <description>No IMU sample accepted yet.</description>
      </entry>
      <entry value="1" name="ROCKETALIGN_PHASE_WARMUP">
        <description>Collecting data before the first coarse solution.</description>
      </entry>
      <entry value="2" name="ROCKETALIGN_PHASE_COARSE">
        <description>Inertial-frame (i_b0) coarse alignment running; attitude is approximate.</description>
      </entry>
      <entry value="3" name="ROCKETALIGN_PHASE_FINE">
        <description>Kalman fine alignment running; gyro drift being estimated.</description>
      </entry>
      <entry value="4" name="ROCKETALIGN_PHASE_ALIGNED">
        <description>Alignment complete; attitude propagated from the gyros with the estimated drift removed.</description>
      </entry>
    </enum>
    <enum name="ROCKETALIGN_STATUS_FLAGS" bitmask="true">
      <description>State bits of ROCKETALIGN_ALIGN_STATUS.</description>
      <entry value="1" name="ROCKETALIGN_STATUS_IMU_FRESH">
        <description>The active IMU source delivered samples within the IMU timeout.</description>
      </entry>
      <entry value="2" name="ROCKETALIGN_STATUS_ATTITUDE_VALID">
        <description>An attitude solution exists (ATTITUDE_QUATERNION is being sent).</description>
      </entry>
      <entry value="4" name="ROCKETALIGN_STATUS_GYRO_HEALTHY">
        <description>No gyro sample was rejected in the last status period.</description>
      </entry>
      <entry value="8" name="ROCKETALIGN_STATUS_ACCEL_HEALTHY">
        <description>No accelerometer sample was rejected in the last status period.</description>
      </entry>
      <entry value="16" name="ROCKETALIGN_STATUS_MOTION">
        <description>Motion beyond a swaying pad was seen recently: accuracy at risk.</description>
      </entry>
      <entry value="32" name="ROCKETALIGN_STATUS_PARAMS_PENDING">
        <description>Changed parameters wait for the next alignment.</description>
      </entry>
      <entry value="64" name="ROCKETALIGN_STATUS_SIGNING">
        <description>MAVLink 2 signing is active on outgoing frames.</description>
      </entry>
      <entry value="128" name="ROCKETALIGN_STATUS_HEADING_UNOBSERVABLE">
        <description>The heading's 1-sigma (attitude_sigma[2]) exceeds the configured limit: the heading is not observable with this IMU's gyro drift; use it only within that sigma.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <!-- PROTOCOL_VERSION is a standard message (MAVLink's minimal/common set) that the XML files
         bundled with pymavlink 2.4.x leave out. Same name, id and fields as upstream, so the
         CRC extra (217) matches what QGroundControl and MAVSDK expect. mavgen refuses a
         duplicate, so this goes the day the included XML carries it again. -->
    <message id="300" name="PROTOCOL_VERSION">
      <description>Version and capability of protocol version. This message can be requested with MAV_CMD_REQUEST_MESSAGE and is used as part of the handshaking to establish which MAVLink version should be used on the network.</description>
      <field type="uint16_t" name="version">Currently active MAVLink version number * 100: v1.0 is 100, v2.0 is 200, etc.</field>
      <field type="uint16_t" name="min_version">Minimum MAVLink version supported</field>
      <field type="uint16_t" name="max_version">Maximum MAVLink version supported (set to the same value as version by default)</field>
      <field type="uint8_t[8]" name="spec_version_hash">The first 8 bytes (not characters printed in hex!) of the git hash.</field>
      <field type="uint8_t[8]" name="library_version_hash">The first 8 bytes (not characters printed in hex!) of the git hash.</field>
    </message>
    <message id="50100" name="ROCKETALIGN_DRIFT_ESTIMATE">
      <description>Sensor error estimates of the fine-alignment Kalman filter, IMU body axes FRD. NaN where not (yet) estimated; the vertical accelerometer bias is not a filter state and is always NaN.</description>
      <field type="uint64_t" name="time_usec" units="us">IMU time (HIGHRES_IMU.time_usec) the estimate refers to.</field>
      <field type="float[3]" name="gyro_drift" units="deg/h">Gyro constant drift x, y, z (FRD).</field>
      <field type="float[3]" name="gyro_drift_sigma" units="deg/h">1-sigma of gyro_drift.</field>
      <field type="float[3]" name="accel_bias" units="ug">Accelerometer bias x, y, z (FRD); z is NaN.</field>
      <field type="float[3]" name="accel_bias_sigma" units="ug">1-sigma of accel_bias.</field>
      <field type="uint8_t" name="phase" enum="ROCKETALIGN_PHASE">Alignment phase.</field>
    </message>
    <message id="50101" name="ROCKETALIGN_ALIGN_STATUS">
      <description>Progress of the alignment and the input counters of the alignment core (cumulative since the gateway started).</description>
      <field type="uint64_t" name="time_usec" units="us">IMU time of the current solution, 0 before the first sample.</field>
      <field type="float" name="elapsed" units="s">Sensor time since this alignment started.</field>
      <field type="float" name="progress">Progress towards ALIGNED, 0..1.</field>
      <field type="float[3]" name="attitude_sigma" units="rad">1-sigma misalignment about north, east, down (the third is the heading 1-sigma); NaN before fine alignment.</field>
      <field type="uint8_t" name="phase" enum="ROCKETALIGN_PHASE">Alignment phase.</field>
      <field type="uint16_t" name="flags" enum="ROCKETALIGN_STATUS_FLAGS" display="bitmask">State bits.</field>
      <field type="uint16_t" name="restarts">Alignments restarted (command, input gap, clock reset, new parameters).</field>
      <field type="uint32_t" name="samples_in">IMU samples offered to the alignment.</field>
      <field type="uint32_t" name="samples_accepted">Samples accepted.</field>
      <field type="uint32_t" name="nonfinite">Samples dropped: NaN/inf field.</field>
      <field type="uint32_t" name="implausible">Samples dropped: beyond sensor full scale.</field>
      <field type="uint32_t" name="time_faults">Samples dropped: repeated, duplicated or backward time stamp.</field>
      <field type="uint32_t" name="gaps_bridged">Drop-outs up to the maximum gap that were bridged.</field>
      <field type="uint32_t" name="samples_missing">Samples missing inside bridged drop-outs.</field>
      <field type="uint16_t" name="gap_restarts">Alignments restarted by an input gap.</field>
      <field type="uint16_t" name="time_resets">Alignments restarted by a sensor clock reset.</field>
      <field type="uint32_t" name="motion_samples">Samples showing motion beyond a swaying pad.</field>
    </message>
    <message id="50102" name="ROCKETALIGN_INPUT_STATUS">
      <description>Link and decoder counters of one IMU source (cumulative since the gateway started).</description>
      <field type="uint8_t" name="source">Index of the IMU source (order of the --imu options).</field>
      <field type="uint8_t" name="active">1 if this source feeds the alignment.</field>
      <field type="uint8_t" name="imu_sysid">System id of the IMU locked on to, 0 before lock.</field>
      <field type="uint8_t" name="imu_compid">Component id of the IMU locked on to, 0 before lock.</field>
      <field type="uint8_t" name="imu_instance">HIGHRES_IMU id of the IMU locked on to.</field>
      <field type="uint32_t" name="age_ms" units="ms">Gateway time since the last accepted sample, UINT32_MAX if none.</field>
      <field type="float" name="rate" units="Hz">Sample rate measured over the last status period.</field>
      <field type="uint32_t" name="samples">Samples taken from the locked IMU (HIGHRES_IMU, or CAN IMU samples).</field>
      <field type="uint32_t" name="frames">Frames decoded on this link (MAVLink frames; CAN frames for a CAN IMU).</field>
      <field type="uint32_t" name="bad_bytes">Bytes that were not part of a frame (junk, truncated frames).</field>
      <field type="uint32_t" name="crc_errors">Frames with a bad checksum or length.</field>
      <field type="uint32_t" name="mavlink1">MAVLink 1 frames rejected.</field>
      <field type="uint32_t" name="unknown_ids">Frames with a message id outside the dialect (rejected).</field>
      <field type="uint32_t" name="signing_rejected">Frames rejected by the link's signing policy.</field>
      <field type="uint32_t" name="foreign_imu">HIGHRES_IMU frames from another IMU (ignored).</field>
      <field type="uint32_t" name="incomplete">HIGHRES_IMU frames without gyro and accelerometer fields marked updated.</field>
      <field type="uint32_t" name="seq_lost">Samples missing according to the IMU's sequence numbers (MAVLink sequence; a CAN IMU's sample counter).</field>
    </message>
  </messages>
</mavlink>
