"""swarmctl.mocap: OptiTrack motion capture over NatNet.

* :mod:`~swarmctl.mocap.natnet`: pure parsers of the NatNet wire format (3.x, 4.x).
* :mod:`~swarmctl.mocap.frames`: Motive frame ↔ PX4 local NED.
* :mod:`~swarmctl.mocap.client`: :class:`~swarmctl.mocap.client.NatNetClient` (asyncio UDP).
* :mod:`~swarmctl.mocap.emulator`: a Motive stand-in and the frame encoder.
* :mod:`~swarmctl.mocap.emulate_cmd`: the ``mocap-emulate`` sub-command.
* :mod:`~swarmctl.mocap.bridge`: :class:`~swarmctl.mocap.bridge.MocapBridge` (poses to PX4 as
  VISION_POSITION_ESTIMATE, z / v_z to the agents) and the agents' :class:`~swarmctl.mocap.bridge.DroneMocap`.
* :mod:`~swarmctl.mocap.vertical`, :mod:`~swarmctl.mocap.dropout`, :mod:`~swarmctl.mocap.forward`: its pure
  pieces (v_z estimate, dropout state machine, covariance / timestamps / pacing).
* :mod:`~swarmctl.mocap.sim_truth`: the mock fleet's Motive (the vehicles' true poses).

See docs/mocap.md.
"""
