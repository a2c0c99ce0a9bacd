"""One drone's agent: the pure core (:mod:`.core`, the tick and its transitions), the role
policies (:mod:`.policies`), the controller stack (:mod:`.stack`) and the asyncio shell that flies
them in real time (:mod:`.shell`)."""

from swarmctl.agent.core import AgentCore, CommandSlot, FlightPlan, PeerView, make_core, make_policy, make_reference
from swarmctl.agent.policies import NEIGHBOUR_DOWN_MODES, EnduranceLimits
from swarmctl.agent.shell import DESCENT_PERIOD_S, KILL_ATTEMPTS, Agent, AgentResult
from swarmctl.agent.stack import ControllerParams, Controllers, build_controllers
from swarmctl.log_schema import GAIN_COLUMN_PREFIX, LOG_COLUMNS, gain_names, log_columns

__all__ = [
    "DESCENT_PERIOD_S",
    "GAIN_COLUMN_PREFIX",
    "KILL_ATTEMPTS",
    "LOG_COLUMNS",
    "NEIGHBOUR_DOWN_MODES",
    "Agent",
    "AgentCore",
    "AgentResult",
    "CommandSlot",
    "ControllerParams",
    "Controllers",
    "EnduranceLimits",
    "FlightPlan",
    "PeerView",
    "build_controllers",
    "gain_names",
    "log_columns",
    "make_core",
    "make_policy",
    "make_reference",
]
