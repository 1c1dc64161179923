<?xml version="1.0"?>
<!-- The SANS navigation unit's MAVLink dialect: common.xml plus the unit's own messages.
     Message ids 45000-45099 are ours (dialect/README.md says why that range). -->
<mavlink>
  <include>common.xml</include>
  <version>1</version>
  <dialect>45</dialect>
  <enums>
    <enum name="SANS_SENSOR_FLAGS" bitmask="true">
      <description>Sensors that have delivered recently.</description>
      <entry value="1" name="SANS_SENSOR_IMU"><description>Strapdown IMU (gyros and accelerometers).</description></entry>
      <entry value="2" name="SANS_SENSOR_COMPASS"><description>Magnetic compass.</description></entry>
      <entry value="4" name="SANS_SENSOR_WATER_SPEED"><description>Speed through the water.</description></entry>
      <entry value="8" name="SANS_SENSOR_DEPTH"><description>Depth (pressure) sensor.</description></entry>
      <entry value="16" name="SANS_SENSOR_GPS"><description>GPS receiver, a fix fused in the last 3 s.</description></entry>
    </enum>
    <enum name="SANS_CURRENT_FLAGS" bitmask="true">
      <description>State of the water-current estimate.</description>
      <entry value="1" name="SANS_CURRENT_CONVERGED"><description>The estimate has settled: with the complementary filter, 120 GPS fixes fused since the start or the last reset; with the Kalman filter, both 1-sigma below 0.05 m/s.</description></entry>
      <entry value="2" name="SANS_CURRENT_HELD"><description>No GPS: the estimate is held at its last value.</description></entry>
    </enum>
  </enums>
  <messages>
    <!-- ardupilotmega.xml's VISION_POSITION_DELTA, copied field for field (name, type, order:
         the CRC extra, 106, is computed from them), so that the unit can send what ArduSub's
         DVL drivers send without taking in all of ardupilotmega and its includes. -->
    <message id="11011" name="VISION_POSITION_DELTA">
      <description>Camera vision based attitude and position deltas.</description>
      <field name="time_usec" type="uint64_t" units="us">Timestamp (synced to UNIX time or since system boot).</field>
      <field name="time_delta_usec" type="uint64_t" units="us">Time since the last reported camera frame.</field>
      <field type="float[3]" name="angle_delta" units="rad">Defines a rotation vector [roll, pitch, yaw] to the current MAV_FRAME_BODY_FRD from the previous MAV_FRAME_BODY_FRD.</field>
      <field type="float[3]" name="position_delta" units="m">Change in position to the current MAV_FRAME_BODY_FRD from the previous FRAME_BODY_FRD rotated to the current MAV_FRAME_BODY_FRD.</field>
      <field type="float" name="confidence" units="%">Normalised confidence value from 0 to 100.</field>
    </message>
    <message id="45000" name="SANS_CURRENT">
      <description>The unit's estimate of the water current (the apparent current of the SANS filter: the velocity the water gives the vehicle over the ground). Mirrored as NAMED_VALUE_FLOAT "CUR_N" and "CUR_E".</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Time since the unit started.</field>
      <field type="float" name="current_n" units="m/s">Current toward north.</field>
      <field type="float" name="current_e" units="m/s">Current toward east.</field>
      <field type="float" name="current_n_sigma" units="m/s">1-sigma uncertainty of current_n; NaN if the estimator gives none.</field>
      <field type="float" name="current_e_sigma" units="m/s">1-sigma uncertainty of current_e; NaN if the estimator gives none.</field>
      <field type="uint8_t" name="quality" units="%">Confidence in the estimate, 0 (none) to 100 (converged): the complementary filter's share of 120 fixes; the Kalman filter's 0.05 m/s over the larger 1-sigma.</field>
      <field type="uint8_t" name="flags" enum="SANS_CURRENT_FLAGS" display="bitmask">State of the estimate.</field>
    </message>
    <message id="45001" name="SANS_FILTER_STATUS">
      <description>Health of the navigation filter: biases, the latest innovations, live sensors and rejected inputs.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Time since the unit started.</field>
      <field type="float" name="gyro_bias_x" units="rad/s">Estimated gyro bias, body x (forward).</field>
      <field type="float" name="gyro_bias_y" units="rad/s">Estimated gyro bias, body y (right).</field>
      <field type="float" name="gyro_bias_z" units="rad/s">Estimated gyro bias, body z (down).</field>
      <field type="float" name="compass_innovation" units="rad">Latest corrected compass heading minus the estimate.</field>
      <field type="float" name="water_speed_innovation" units="m/s">Latest water speed minus the estimated speed through the water.</field>
      <field type="float" name="gps_innovation_n" units="m">Latest fix minus the predicted position, north.</field>
      <field type="float" name="gps_innovation_e" units="m">Latest fix minus the predicted position, east.</field>
      <field type="float" name="time_since_gps" units="s">Time since the last fused GPS fix; NaN before the first.</field>
      <field type="uint32_t" name="rejected_imu">IMU samples rejected since start.</field>
      <field type="uint32_t" name="rejected_compass">Compass readings rejected since start.</field>
      <field type="uint32_t" name="rejected_water_speed">Water speed readings rejected since start.</field>
      <field type="uint32_t" name="rejected_depth">Depth readings rejected since start.</field>
      <field type="uint32_t" name="rejected_gps">GPS fixes rejected since start.</field>
      <field type="uint8_t" name="sensors_live" enum="SANS_SENSOR_FLAGS" display="bitmask">Sensors that have delivered recently.</field>
      <field type="uint8_t" name="estimator">0: complementary filter, 1: Kalman filter.</field>
      <field type="uint8_t" name="aligned">1 once the calibration at rest has finished.</field>
    </message>
  </messages>
</mavlink>
