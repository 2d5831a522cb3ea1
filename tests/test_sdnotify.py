"""apfd.shell.sdnotify against a fake NOTIFY_SOCKET (a bound AF_UNIX datagram socket)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from apfd.shell.sdnotify import Notifier
from notify_listener import NotifyListener

WAIT_S = 2.0  # bound on every receive; messages on a local socket arrive at once


@pytest.fixture
def listener(tmp_path: Path):
    with NotifyListener(str(tmp_path / "notify.sock")) as fake:
        yield fake


def _fields(listener: NotifyListener) -> dict[str, str]:
    message = listener.receive(WAIT_S)
    assert message is not None, "no notification arrived"
    return message.fields


def test_messages_reach_a_path_socket(listener: NotifyListener) -> None:
    notifier = Notifier.from_env(listener.env())
    assert notifier.enabled

    assert notifier.ready() is True
    assert _fields(listener) == {"READY": "1"}
    assert notifier.status("waiting_for_gps") is True
    assert _fields(listener) == {"STATUS": "waiting_for_gps"}
    assert notifier.watchdog() is True
    assert _fields(listener) == {"WATCHDOG": "1"}
    assert notifier.stopping("shutting down") is True
    assert _fields(listener) == {"STOPPING": "1", "STATUS": "shutting down"}
    assert notifier.extend_timeout(1.5) is True
    assert _fields(listener) == {"EXTEND_TIMEOUT_USEC": "1500000"}
    assert (notifier.sent, notifier.failed) == (5, 0)


def test_ready_with_status_is_one_datagram(listener: NotifyListener) -> None:
    notifier = Notifier.from_env(listener.env())
    notifier.ready("avoiding")
    message = listener.receive(WAIT_S)
    assert message is not None
    assert message.raw == "READY=1\nSTATUS=avoiding"
    assert listener.receive(0.05) is None


def test_sender_pid_is_this_process(listener: NotifyListener) -> None:
    # NotifyAccess=main: systemd accepts only datagrams whose credentials name the main pid.
    Notifier.from_env(listener.env()).watchdog()
    message = listener.receive(WAIT_S)
    assert message is not None and message.pid == os.getpid()


def test_abstract_socket() -> None:
    name = f"@apfd-test-{uuid.uuid4().hex}"
    with NotifyListener(name) as fake:
        notifier = Notifier.from_env({"NOTIFY_SOCKET": name})
        assert notifier.watchdog() is True
        assert _fields(fake) == {"WATCHDOG": "1"}


def test_status_cannot_inject_fields(listener: NotifyListener) -> None:
    notifier = Notifier.from_env(listener.env())
    notifier.status("holding\nREADY=1\n" + "x" * 1000)
    fields = _fields(listener)
    assert "READY" not in fields
    assert fields["STATUS"].startswith("holding READY=1 x")
    assert len(fields["STATUS"]) <= 200


def test_unset_is_a_no_op(tmp_path: Path) -> None:
    notifier = Notifier.from_env({})
    assert not notifier.enabled
    assert notifier.ready() is False
    assert notifier.status("x") is False
    assert notifier.watchdog() is False
    assert notifier.stopping() is False
    assert (notifier.sent, notifier.failed, notifier.last_error) == (0, 0, None)
    assert notifier.watchdog_interval_s() is None
    assert notifier._sock is None  # no socket was even opened


def test_from_env_reads_os_environ(listener: NotifyListener, monkeypatch) -> None:
    monkeypatch.setenv("NOTIFY_SOCKET", listener.address)
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    notifier = Notifier.from_env()
    assert notifier.watchdog_interval_s() == 2.0
    notifier.watchdog()
    assert _fields(listener) == {"WATCHDOG": "1"}


@pytest.mark.parametrize(
    ("env", "expected_s"),
    [
        ({"WATCHDOG_USEC": "2000000"}, 2.0),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "4242"}, 2.0),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "999999"}, None),  # another process's
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "-5"}, None),
        ({"WATCHDOG_USEC": "two"}, None),
        ({"WATCHDOG_PID": "4242"}, None),
        ({}, None),
    ],
)
def test_watchdog_interval(env: dict[str, str], expected_s: float | None) -> None:
    assert Notifier.from_env(env, pid=4242).watchdog_interval_s() == expected_s


def test_bad_watchdog_value_is_reported_not_raised() -> None:
    notifier = Notifier.from_env({"WATCHDOG_USEC": "two"}, pid=1)
    assert notifier.last_error is not None and "WATCHDOG_USEC" in notifier.last_error


@pytest.mark.parametrize("address", ["relative/notify.sock", "vsock:2:1234", "@"])
def test_unsupported_address_disables_with_reason(address: str) -> None:
    notifier = Notifier.from_env({"NOTIFY_SOCKET": address})
    assert not notifier.enabled
    assert notifier.ready() is False
    assert notifier.last_error is not None and "unsupported" in notifier.last_error


def test_failed_send_is_counted_not_raised(tmp_path: Path) -> None:
    notifier = Notifier.from_env({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens.sock")})
    assert notifier.enabled
    assert notifier.ready() is False
    assert notifier.watchdog() is False
    assert (notifier.sent, notifier.failed) == (0, 2)
    assert "FileNotFoundError" in (notifier.last_error or "")
    assert notifier.counters() == {"notify_sent": 0, "notify_failed": 2}


def test_full_receive_queue_fails_without_blocking(tmp_path: Path) -> None:
    # Nobody reads: the socket queue fills; a blocking send would hang the control loop.
    path = str(tmp_path / "full.sock")
    receiver = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    receiver.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
    receiver.bind(path)
    try:
        notifier = Notifier.from_env({"NOTIFY_SOCKET": path})
        results = [notifier.watchdog() for _ in range(5000)]
        assert results[0] is True
        assert notifier.failed > 0
        assert notifier.sent + notifier.failed == 5000
        assert "BlockingIOError" in (notifier.last_error or "")
    finally:
        receiver.close()


def test_socket_recreated_receiver_keeps_working(tmp_path: Path) -> None:
    # systemd re-executing keeps the path; a receiver that comes back is reached again.
    path = str(tmp_path / "notify.sock")
    notifier = Notifier.from_env({"NOTIFY_SOCKET": path})
    with NotifyListener(path) as first:
        notifier.status("one")
        assert _fields(first) == {"STATUS": "one"}
    assert notifier.status("lost") is False
    with NotifyListener(path) as second:
        notifier.status("two")
        assert _fields(second) == {"STATUS": "two"}


def test_child_process_notifies_with_its_own_pid(listener: NotifyListener) -> None:
    # The shape of the daemon end-to-end test: a subprocess with NOTIFY_SOCKET set.
    code = (
        "from apfd.shell.sdnotify import Notifier\n"
        "n = Notifier.from_env()\n"
        "n.ready('ready'); n.watchdog(); n.stopping()\n"
    )
    env = {**os.environ, **listener.env(), "WATCHDOG_USEC": "2000000"}
    child = subprocess.Popen([sys.executable, "-c", code], env=env)
    assert child.wait(timeout=30) == 0
    stopping, seen = listener.wait_for(lambda m: "STOPPING" in m.fields, WAIT_S)
    assert stopping is not None
    assert [m.raw for m in seen] == ["READY=1\nSTATUS=ready", "WATCHDOG=1", "STOPPING=1"]
    assert {m.pid for m in seen} == {child.pid}


def test_listener_rejects_bad_address() -> None:
    with pytest.raises(ValueError, match="absolute path"):
        NotifyListener("notify.sock")
