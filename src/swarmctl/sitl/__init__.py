"""swarmctl.sitl: real PX4 firmware in software-in-the-loop (PX4 SITL with the SIH quadrotor).

* :mod:`swarmctl.sitl.instances` starts and stops PX4 SITL instances from a PX4 build folder;
* :mod:`swarmctl.sitl.truth` reads SIH's ground truth (HIL_STATE_QUATERNION) and serves it to a
  NatNet emulator, so the agents fly on mocap-grade state exactly as in a lab with OptiTrack.
"""
