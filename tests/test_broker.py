"""Brokers: mosquitto subprocess and embedded amqtt start, serve, stop, fail clearly."""

from __future__ import annotations

import asyncio
import os
import pwd
import signal
import socket
import subprocess
import sys

import aiomqtt
import pytest

from swarmctl.bus.broker import AmqttProcess, BrokerError, EmbeddedBroker, MosquittoBroker, free_tcp_port


def accepts(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return True
    except OSError:
        return False


async def pub_sub_once(port: int) -> bytes:
    async with aiomqtt.Client("127.0.0.1", port, identifier="t-sub", timeout=5) as sub:
        await sub.subscribe("t/x")
        async with aiomqtt.Client("127.0.0.1", port, identifier="t-pub", timeout=5) as pub:
            await pub.publish("t/x", b"hello", qos=1)
        async for message in sub.messages:
            return message.payload


def test_mosquitto_starts_serves_stops_and_keeps_log():
    broker = MosquittoBroker()
    with broker:
        assert broker.running and broker.url == f"mqtt://127.0.0.1:{broker.port}"
        assert accepts(broker.port)
        conf = (broker.workdir / "mosquitto.conf").read_text()
        assert f"listener {broker.port} 127.0.0.1" in conf
        if os.geteuid() == 0:
            try:
                uid = pwd.getpwnam("mosquitto").pw_uid
            except KeyError:
                uid = None
            if uid is not None:  # the dropped-privilege broker must own its files
                assert broker.workdir.stat().st_uid == uid
                assert (broker.workdir / "mosquitto.conf").stat().st_uid == uid
        workdir = broker.workdir
    assert not broker.running
    assert not accepts(broker.port)
    assert not workdir.exists()
    assert "running" in broker.log_text()


async def test_mosquitto_async_context_and_pub_sub():
    async with MosquittoBroker() as broker:
        assert await pub_sub_once(broker.port) == b"hello"
    assert not broker.running


def test_mosquitto_missing_binary_says_how_to_install(tmp_path):
    broker = MosquittoBroker(binary=str(tmp_path / "no-such-mosquitto"))
    with pytest.raises(BrokerError, match="apt-get install -y mosquitto"):
        broker.start()


def test_secure_broker_without_mosquitto_says_so_in_one_line(tmp_path):
    """issue 33: ``swarmctl secure broker`` without mosquitto ended in a traceback (exit 1: "a bug")."""
    from swarm_configs import swarm_config, swarmctl

    cfg = swarm_config(tmp_path, edit=lambda d: d.update(security={"secrets": str(tmp_path / "secrets")}))
    missing = str(tmp_path / "no-such-mosquitto")
    p = swarmctl("secure", "broker", "--graph", str(cfg), "--port", str(free_tcp_port()),
                 env={"SWARMCTL_MOSQUITTO": missing})
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.strip() == (f"swarmctl secure broker: mosquitto binary not found at {missing!r} "
                                "($SWARMCTL_MOSQUITTO); install it with: apt-get install -y mosquitto")


def test_mosquitto_port_in_use_fails_with_log():
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        broker = MosquittoBroker(port=port)
        try:
            with pytest.raises(BrokerError):
                broker.start()
        finally:
            broker.stop()


def test_mosquitto_restart_keeps_port_and_kill_is_a_crash():
    with MosquittoBroker() as broker:
        port, pid = broker.port, broker.pid
        broker.kill()
        assert not broker.running and not accepts(port)
        broker.restart()
        assert broker.running and broker.port == port and broker.pid != pid
        assert accepts(port)


async def test_embedded_broker_start_stop_and_pub_sub():
    broker = EmbeddedBroker()
    assert not broker.running
    await broker.start()
    try:
        assert broker.url == f"mqtt://127.0.0.1:{broker.port}"
        assert await pub_sub_once(broker.port) == b"hello"
    finally:
        await broker.stop()
    assert not accepts(broker.port)
    await broker.stop()  # idempotent


async def test_embedded_broker_given_port_and_port_in_use():
    port = free_tcp_port()
    async with EmbeddedBroker(port=port) as broker:
        assert broker.port == port and accepts(port)
        with pytest.raises(BrokerError):
            await EmbeddedBroker(port=port).start()


async def test_embedded_broker_refuses_mqtt5():
    async with EmbeddedBroker() as broker:
        with pytest.raises(aiomqtt.MqttError):
            async with aiomqtt.Client("127.0.0.1", broker.port, timeout=5,
                                      protocol=aiomqtt.ProtocolVersion.V5):
                pass


async def test_amqtt_process_serves_from_another_process_and_stops(tmp_path):
    """``swarmctl fly``'s default broker: amqtt in a child process, off the agents' event loop."""
    broker = AmqttProcess(log_path=tmp_path / "broker.log")
    await broker.start()
    try:
        assert broker.running and broker.pid != os.getpid()
        assert broker.url == f"mqtt://127.0.0.1:{broker.port}"
        assert await pub_sub_once(broker.port) == b"hello"
        pid = broker.pid
    finally:
        await broker.stop()
    assert not broker.running and not accepts(broker.port)
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # reaped, not left behind
    await broker.stop()  # idempotent


async def test_amqtt_process_port_in_use_names_the_port():
    async with AmqttProcess() as broker:
        with pytest.raises(BrokerError, match=f"amqtt could not start on mqtt://127.0.0.1:{broker.port}"):
            await AmqttProcess(port=broker.port).start()
        assert await pub_sub_once(broker.port) == b"hello"  # the first one still serves


async def test_amqtt_process_ignores_ctrl_c_of_the_terminal_and_ends_with_its_parent(tmp_path):
    """A Ctrl-C at the terminal goes to swarmctl's process group, not to the broker (the agents say
    goodbye through it first); when the process that started it dies, the broker goes too."""
    script = tmp_path / "parent.py"
    script.write_text(
        "import asyncio, sys\n"
        "from swarmctl.bus.broker import AmqttProcess\n"
        "async def main():\n"
        "    b = await AmqttProcess().start()\n"
        "    print(b.pid, b.port, flush=True)\n"
        "    await asyncio.sleep(60)\n"
        "asyncio.run(main())\n")
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        pid, port = (int(x) for x in (await asyncio.to_thread(parent.stdout.readline)).split())
        assert os.getpgid(pid) != os.getpgid(parent.pid)  # its own session: the terminal's Ctrl-C misses it
        assert accepts(port)
        parent.kill()  # SIGKILL: no cleanup code runs in the parent
        parent.wait(timeout=10)
        for _ in range(100):
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                break
            await asyncio.sleep(0.1)
        else:
            os.kill(pid, signal.SIGKILL)
            pytest.fail("the broker outlived the process that started it by 10 s")
    finally:
        if parent.poll() is None:
            parent.kill()
