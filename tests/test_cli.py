"""swarmctl.cli: what every command shares (the sub-commands are tested in their own modules)."""

from __future__ import annotations

import subprocess
import sys

from swarm_configs import swarmctl


def test_an_unknown_event_loop_is_a_clear_error():
    proc = swarmctl("check", "--graph", "three_chain.yaml", env={"SWARMCTL_EVENT_LOOP": "trio"})
    assert proc.returncode == 2 and "SWARMCTL_EVENT_LOOP='trio': expected 'asyncio' or 'uvloop'" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_uvloop_is_accepted():
    proc = swarmctl("check", "--graph", "three_chain.yaml", env={"SWARMCTL_EVENT_LOOP": "uvloop"})
    assert proc.returncode == 0, proc.stderr


def test_help_version_and_a_mistyped_command_import_no_command_module():
    # swarmctl --help took 3-5 s: it imported every command's module (SciPy for identify, textual)
    code = ("import contextlib, sys\n"
            "from swarmctl.cli import COMMANDS, main\n"
            "for argv in (['--help'], ['--version'], ['flyy'], []):\n"
            "    with contextlib.suppress(SystemExit):\n"
            "        main(argv)\n"
            "loaded = sorted(m for m, _ in COMMANDS.values() if m in sys.modules)\n"
            "print('LOADED', loaded, 'scipy' in sys.modules)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "LOADED [] False" in proc.stdout, (proc.stdout, proc.stderr)
    assert "invalid choice: 'flyy'" in proc.stderr and "identify" in proc.stdout  # the list is still there
