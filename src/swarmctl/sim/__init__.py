"""swarmctl.sim"""
