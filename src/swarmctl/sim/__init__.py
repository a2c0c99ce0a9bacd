"""swarmctl.sim: simulated vehicles.

``plant`` / ``battery`` (shared physics) and ``fastsim`` belong to other owners. The mock PX4
is ``px4_params`` (parameters), ``px4_modes`` (flight logic), ``px4_control`` (position
controller), ``px4_estimator`` (estimate / mocap), ``vehicle`` (MAVLink endpoint + physics
loop) and ``fleet`` (N vehicles in one process); see docs/mock_px4.md. Nothing is imported
here so that ``import swarmctl.sim.plant`` stays cheap.
"""
