<?xml version="1.0"?>
<!--
  famdq: the FAM-DQ project MAVLink dialect (owner: H4, famdq_link/mavlink/).

  It includes common.xml (and through it standard.xml and minimal.xml), so one MAVLink object
  built from this dialect decodes every common message as well. Those three definitions are
  the public, MIT-licensed MAVLink protocol XMLs; they are not copied here: regen.py takes them
  from the pinned pymavlink wheel (pymavlink/dialects/v20/), which ships them.

  Message ids 52500-52501: a private range, checked to collide with no message of pymavlink
  2.4.50's all.xml (whose ids near here are 52000, 52001 and 60000+). Stock firmware has no
  definition for these ids and does not act on them.
-->
<mavlink>
  <include>common.xml</include>
  <dialect>52</dialect>
  <messages>
    <message id="52500" name="FAMDQ_MODULE_FF">
      <description>Feed-forward from the FAM-DQ central controller to one module flight controller
        (ARCHITECTURE.md, MODEL.md "At the MAVLink boundary"). Module-1 gets its driving torque
        tau_d1 about y_b with the axis y_b in NED; both modules get their constrained axis z_c in
        NED (module-1: z_b of the frame, module-2: z_c of the C-frame), which the module's attitude
        controller projects out. Without a fresh one (older than 0.2 s) the module projects out
        its own body z.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Timestamp (time since system boot) of the sender.</field>
      <field type="uint8_t" name="target_system">System ID of the module flight controller.</field>
      <field type="uint8_t" name="target_component">Component ID of the module flight controller.</field>
      <field type="float" name="tau_ff_nm" units="Nm">Module-1's driving torque tau_d1 about tau_axis_ned (paper eq. tau_d1); 0 for module-2.</field>
      <field type="float[3]" name="tau_axis_ned">Unit axis of tau_ff_nm in NED (module-1's y_b).</field>
      <field type="float[3]" name="z_c_ned">Unit constrained axis of the module in NED (the axis its attitude controller projects out).</field>
    </message>
    <message id="52501" name="FAMDQ_LINK_STATS">
      <description>Per-link statistics as seen by the receiving end of one MAVLink link (for telemetry).</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Timestamp (time since system boot) of the sender.</field>
      <field type="uint8_t" name="peer_system">System ID of the peer this link talks to.</field>
      <field type="uint32_t" name="packets_received">Packets received from the peer.</field>
      <field type="uint32_t" name="packets_lost">Packets lost, from gaps in the peer's sequence numbers.</field>
      <field type="uint16_t" name="unsigned_dropped">Unsigned packets dropped while signing is on.</field>
      <field type="uint16_t" name="bad_signature_dropped">Packets dropped for a wrong signature.</field>
      <field type="uint16_t" name="replay_dropped">Packets dropped as replays (timestamp not newer than the stream's last).</field>
      <field type="uint32_t" name="rtt_us" units="us">Round trip time from TIMESYNC; 0 if unknown.</field>
    </message>
  </messages>
</mavlink>
