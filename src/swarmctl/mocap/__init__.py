"""swarmctl.mocap"""
