"""swarmctl.mocap: OptiTrack motion capture over NatNet.

* :mod:`~swarmctl.mocap.natnet`: pure parsers of the NatNet wire format (3.x, 4.x).
* :mod:`~swarmctl.mocap.frames`: Motive frame ↔ PX4 local NED.
* :mod:`~swarmctl.mocap.client`: :class:`~swarmctl.mocap.client.NatNetClient` (asyncio UDP).
* :mod:`~swarmctl.mocap.emulator`: a Motive stand-in and the frame encoder.
* :mod:`~swarmctl.mocap.emulate_cmd`: the ``mocap-emulate`` sub-command.

See docs/mocap.md.
"""
