<?xml version="1.0"?>
<!--
  quadpayload MAVLink dialect: common.xml plus the payload's true state (evaluation only) and
  the cable-angle encoder's reading.

  Regenerate the shipped Python module after editing this file:
      .venv/bin/python -m quadpayload.sim.wire.dialect.generate
  (runs pymavlink's mavgen against the common.xml that the installed pymavlink ships).
-->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <messages>
    <!-- ESC_STATUS is common.xml's message 291 (PX4 streams it), which the common.xml shipped
         with pymavlink 2.4.x lacks: the same definition here, so its CRC_EXTRA (10) and layout are
         the standard ones and any MAVLink 2 client decodes it. Drop it here once pymavlink's
         common.xml has it. -->
    <message id="291" name="ESC_STATUS">
      <description>ESC information for higher rate streaming. Recommended streaming rate is ~10 Hz. Information that changes more slowly is sent in ESC_INFO. It should typically only be streamed on high-bandwidth links (i.e. to a companion computer).</description>
      <field type="uint8_t" name="index" minValue="0" maxValue="60" increment="4">Index of the first ESC in this message.</field>
      <field type="uint64_t" name="time_usec" units="us">Timestamp (UNIX Epoch time or time since system boot). The receiving end can infer timestamp format (since 1.1.1970 or since system boot) by checking for the magnitude the number.</field>
      <field type="int32_t[4]" name="rpm" units="rpm">Reported motor RPM from each ESC (negative for reverse rotation).</field>
      <field type="float[4]" name="voltage" units="V">Voltage measured from each ESC.</field>
      <field type="float[4]" name="current" units="A">Current measured from each ESC.</field>
    </message>
    <message id="52500" name="PAYLOAD_STATE">
      <description>State of the cable-suspended payload, in the same local NED frame and at the same physics instant as LOCAL_POSITION_NED. The cable angles follow the paper's parametrization: the unit vector from the payload to the quadcopter's attachment point is rho = [-sin(beta), -cos(alpha) cos(beta), sin(alpha) cos(beta)] in the world NWU frame, so a payload hanging straight below the quadcopter has alpha = pi/2, beta = 0. On a real airframe the state would come from a cable-angle sensor or motion capture.</description>
      <field type="uint64_t" name="time_usec" units="us">Vehicle time since boot (the physics time of this sample).</field>
      <field type="float" name="x" units="m">Payload position north (local NED frame).</field>
      <field type="float" name="y" units="m">Payload position east (local NED frame).</field>
      <field type="float" name="z" units="m">Payload position down (local NED frame).</field>
      <field type="float" name="vx" units="m/s">Payload velocity north.</field>
      <field type="float" name="vy" units="m/s">Payload velocity east.</field>
      <field type="float" name="vz" units="m/s">Payload velocity down.</field>
      <field type="float" name="alpha" units="rad">Cable angle alpha (paper convention; pi/2 when hanging).</field>
      <field type="float" name="beta" units="rad">Cable angle beta (paper convention; 0 when hanging).</field>
      <field type="float" name="alpha_rate" units="rad/s">Time derivative of alpha.</field>
      <field type="float" name="beta_rate" units="rad/s">Time derivative of beta.</field>
      <field type="float" name="tension" units="N">Magnitude of the cable force.</field>
      <field type="uint8_t" name="taut">1 when the cable is taut, 0 when slack.</field>
    </message>
    <message id="52501" name="CABLE_SENSOR">
      <description>Reading of a two-axis cable-angle encoder at the cable's attachment point, sent by the sensor's own component (MAV_COMP_ID_PERIPHERAL), not the autopilot. The encoder measures the direction d of the cable, the unit vector from the attachment point to the payload, in the quadcopter's body frame FRD, as two gimbal angles: d = Rx(angle_x) Ry(angle_y) e3 = [sin(angle_y), -sin(angle_x) cos(angle_y), cos(angle_x) cos(angle_y)]. A payload hanging straight below a level quadcopter reads (0, 0). The message carries only what the sensor itself measures: the companion rotates d with the attitude to get the cable in the world frame.</description>
      <field type="uint64_t" name="time_usec" units="us">Sample time (vehicle time since boot), not the time of sending.</field>
      <field type="float" name="angle_x" units="rad">Gimbal angle about body x (outer axis): count_x * 2 pi / counts_per_rev.</field>
      <field type="float" name="angle_y" units="rad">Gimbal angle about the inner axis (body y at angle_x = 0): count_y * 2 pi / counts_per_rev.</field>
      <field type="int32_t" name="count_x">Raw encoder count of the outer axis (signed, zero at the encoder's mechanical zero).</field>
      <field type="int32_t" name="count_y">Raw encoder count of the inner axis.</field>
      <field type="uint32_t" name="counts_per_rev">Encoder counts per revolution (4096 for a 12-bit encoder).</field>
      <field type="uint8_t" name="sensor_id">Sensor instance.</field>
      <field type="uint8_t" name="status">Bit 0: reading valid. Other bits reserved (0).</field>
    </message>
  </messages>
</mavlink>
