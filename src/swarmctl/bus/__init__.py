"""swarmctl.bus"""
