"""In-process agents in a test: started with their flight's teardown registered, ended whatever the
test's outcome (issue 37).

A test that fails while its agents fly used to leave them running: its cleanup stopped the mock
vehicles under them, pytest-asyncio then cancelled the agents, and each one's landing (an agent
always lands in its ``finally``) met a vehicle that was gone: PX4 "refused" (no answer), the agent
watched the vehicle it had released for 600 s, and the run hung. :func:`start_agents` registers
:func:`end_agents` on the test's exit stack, after the vehicles, so it runs before they stop.
tests/run_guard.py uses :func:`cancel_agents` on the agents a test left flying anyway.
"""

from __future__ import annotations

import asyncio
import contextlib

from swarmctl.agent import Agent
from swarmctl.bus.schema import CommandAction
from swarmctl.link.drone_link import COMMAND_DRAIN_S

#: Seconds for agents asked to land (the mock lands from 1.5 m in ~3 s) before they are killed.
LAND_S = 30.0
#: Seconds for killed agents (the mock disarms at once) before their tasks are cancelled.
KILL_S = 10.0
#: Seconds for cancelled agents to end, and for their buses to close (their links: COMMAND_DRAIN_S more).
CANCEL_S = 10.0


def start_agents(stack: contextlib.AsyncExitStack, *agents: Agent) -> list[asyncio.Task]:
    """Start ``agents`` (``agent.run()`` each in a task) and push :func:`end_agents` on ``stack``:
    enter the vehicles' context on ``stack`` first, so the agents end while their vehicles still fly."""
    tasks = [asyncio.create_task(a.run(), name=f"agent {a.drone.id}") for a in agents]
    stack.push_async_callback(end_agents, list(agents), tasks)
    return tasks


async def end_agents(agents: list[Agent], tasks: list[asyncio.Task]) -> None:
    """End the agents still running, within ``LAND_S + KILL_S`` and :func:`cancel_agents`' bound: a
    land (as Ctrl-C does), then a kill, then their tasks cancelled and their links and buses closed.
    Nothing to do for agents whose flight is over."""
    running = {a: t for a, t in zip(agents, tasks, strict=True) if not t.done()}
    for action, wait_s in ((CommandAction.LAND, LAND_S), (CommandAction.KILL, KILL_S)):
        if not running:
            return
        for agent in running:
            agent.request_stop(action, "the test is over (tests/agent_support.py)")
        await asyncio.wait(running.values(), timeout=wait_s)
        running = {a: t for a, t in running.items() if not t.done()}
    if running:
        await cancel_agents(list(running))


async def cancel_agents(agents: list[Agent]) -> None:
    """Cancel the flights of ``agents`` and close their MAVSDK links (their UDP ports) and bus
    clients, within ``CANCEL_S + COMMAND_DRAIN_S + CANCEL_S``.

    Cancelled are the tasks of their ``run`` and of the landing each runs shielded (``_finish``),
    again until they end, not the MAVSDK commands in flight: a link waits for those (MAVSDK answers
    or times them out) before it destroys its MAVSDK instance. Destroyed under a pending command,
    the executor thread running it blocks for good, and the event loop's close, then the process's
    exit, wait for that thread."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + CANCEL_S
    while mine := [t for t in asyncio.all_tasks() if not t.done() and _agent_of(t) in agents]:
        if loop.time() > deadline:
            break
        for t in mine:
            t.cancel("the test is over, and the agent did not stop (tests/agent_support.py)")
        await asyncio.wait(mine, timeout=1.0)

    async def close(agent: Agent) -> None:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(agent.link.close(), COMMAND_DRAIN_S + CANCEL_S / 2)
        with contextlib.suppress(Exception):
            await asyncio.wait_for(agent.bus.close(reason="the test is over"), CANCEL_S / 2)

    await asyncio.gather(*(close(a) for a in agents))


def agents_flying(tasks) -> list[Agent]:
    """The agents whose ``run`` (or the landing it runs shielded) one of ``tasks`` runs."""
    return list(dict.fromkeys(a for t in tasks if (a := _agent_of(t)) is not None))


def _agent_of(task: asyncio.Task) -> Agent | None:
    """The agent whose ``run`` or ``_finish`` (its landing and goodbye) ``task`` runs, if it does."""
    coro = task.get_coro()
    if getattr(coro, "cr_code", None) not in _AGENT_CODE or coro.cr_frame is None:
        return None
    return coro.cr_frame.f_locals.get("self")


_AGENT_CODE = (Agent.run.__code__, Agent._finish.__code__)
