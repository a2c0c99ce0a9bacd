"""The lifecycle's transition table (swarmctl.modes): the only mode changes an agent can make."""

from __future__ import annotations

from pathlib import Path

import pytest

from swarmctl.modes import ENDED_MODES, TRANSITIONS, AgentMode, Event, ModeMachine, TransitionError, transition_rows

DOC = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"


def test_docs_print_the_table_of_the_code():
    text = DOC.read_text()
    block = text[text.index("<!-- transitions:begin -->"):text.index("<!-- transitions:end -->")]
    rows = [line for line in block.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert rows == [f"| {a} | `{e}` | {b} |" for a, e, b in transition_rows()]


def test_a_change_the_table_does_not_have_raises_and_changes_nothing():
    changes = []
    m = ModeMachine(lambda: 5.0, on_change=lambda *a: changes.append(a))
    with pytest.raises(TransitionError, match="no transition from init on armed"):
        m.fire(Event.ARMED, "too early")
    assert m.mode == AgentMode.INIT and changes == []
    m.fire(Event.START, "connecting")
    assert (m.mode, m.reason, m.since_s) == (AgentMode.CONNECT, "connecting", 5.0)
    assert changes == [(AgentMode.INIT, AgentMode.CONNECT, Event.START, "connecting")]


def test_a_resume_names_the_mode_it_returns_to():
    m = ModeMachine(lambda: 0.0)
    for e in (Event.START, Event.CONNECTED, Event.ARMING, Event.ARMED, Event.HOLD_COMMAND):
        m.fire(e, "x")
    with pytest.raises(TransitionError, match="name it"):
        m.fire(Event.RESUME_COMMAND, "resume")
    with pytest.raises(TransitionError, match="cannot lead to land"):
        m.fire(Event.RESUME_COMMAND, "resume", to=AgentMode.LAND)
    assert m.fire(Event.RESUME_COMMAND, "resume", to=AgentMode.CLIMB) == AgentMode.CLIMB


def test_no_transition_leaves_an_ended_mode_but_a_failed_vehicle_is_still_landed():
    leaving = {frm for (frm, _event) in TRANSITIONS}
    assert leaving & ENDED_MODES == {AgentMode.FAILED}
    assert {tos for (frm, _e), tos in TRANSITIONS.items() if frm == AgentMode.FAILED} == {frozenset({AgentMode.LAND})}


def test_every_mode_is_reachable_from_init():
    seen, todo = {AgentMode.INIT}, [AgentMode.INIT]
    while todo:
        frm = todo.pop()
        for (f, _e), tos in TRANSITIONS.items():
            if f == frm:
                todo.extend(t for t in tos if t not in seen)
                seen.update(tos)
    assert seen == set(AgentMode)
