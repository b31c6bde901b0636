<?xml version="1.0"?>
<!--
  quadpayload MAVLink dialect: common.xml plus the state of the cable-suspended payload.

  Regenerate the shipped Python module after editing this file:
      .venv/bin/python -m sim.dialect.generate
  (runs pymavlink's mavgen against the common.xml that the installed pymavlink ships).
-->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <messages>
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
  </messages>
</mavlink>
