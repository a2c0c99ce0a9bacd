"""swarmctl: vertical-velocity synchronization of a PX4 drone network (leader PID, follower DMRAC)."""

__version__ = "0.1.0"
