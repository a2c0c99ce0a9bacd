"""swarmctl.control"""
