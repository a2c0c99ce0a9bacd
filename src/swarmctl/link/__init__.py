"""swarmctl.link"""
