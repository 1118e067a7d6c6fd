"""``priorlens inspect``'s address: a port its last run has left (TIME-WAIT connections only) is
free again at once, one another socket listens on is not, and an IPv6 host is printed as a URL a
browser opens."""

from __future__ import annotations

import socket
import time
from urllib.parse import urlsplit

import pytest

from inspector.server import browser_url, check_address
from model.errors import UserError

TIME_WAIT = "06"  # the state column of /proc/net/tcp


def _in_time_wait(port: int) -> bool:
    with open("/proc/net/tcp") as f:
        rows = [line.split() for line in f.readlines()[1:]]
    return any(int(row[1].split(":")[1], 16) == port and row[3] == TIME_WAIT for row in rows)


def _wait_for(condition, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail("the expected socket state did not come")
        time.sleep(0.01)


def test_a_port_with_only_time_wait_connections_left_is_free():
    """The server side closes first, as the inspector does when it exits with a browser tab open:
    its end of the connection stays in TIME-WAIT on the server's port for a minute."""
    with socket.socket() as server:
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as asyncio's servers bind
        server.bind(("127.0.0.1", 0))
        server.listen()
        port = server.getsockname()[1]
        client = socket.create_connection(("127.0.0.1", port))
        accepted, _ = server.accept()
    accepted.close()  # the server's end closes first
    client.recv(1)  # the client reads the server's FIN, then closes its end
    client.close()
    _wait_for(lambda: _in_time_wait(port))
    with socket.socket() as plain, pytest.raises(OSError):  # what check_address did before
        plain.bind(("127.0.0.1", port))
    check_address("127.0.0.1", port)


def test_a_port_another_server_listens_on_is_still_in_use():
    with socket.socket() as other:
        other.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # even one that allows reuse
        other.bind(("127.0.0.1", 0))
        other.listen()
        port = other.getsockname()[1]
        with pytest.raises(UserError, match=f"--port: {port} is in use on 127.0.0.1"):
            check_address("127.0.0.1", port)


@pytest.mark.parametrize(
    "host, url",
    [
        ("127.0.0.1", "http://127.0.0.1:8080"),
        ("localhost", "http://localhost:8080"),
        ("::", "http://[::]:8080"),
        ("::1", "http://[::1]:8080"),
        ("fe80::1%eth0", "http://[fe80::1%25eth0]:8080"),
    ],
)
def test_an_ipv6_host_is_printed_in_brackets(host, url):
    assert browser_url(host, 8080) == url
    parts = urlsplit(url)
    assert parts.port == 8080 and parts.hostname.startswith(host.split("%")[0])


def _has_ipv6() -> bool:
    try:
        with socket.socket(socket.AF_INET6) as s:
            s.bind(("::1", 0))
        return True
    except OSError:
        return False


@pytest.mark.skipif(not _has_ipv6(), reason="IPv6 is not available on this machine")
def test_the_inspector_on_ipv6_prints_its_url_in_brackets(tiny_log, capsys):
    from inspector.server import serve

    with socket.socket(socket.AF_INET6) as s:
        s.bind(("::", 0))
        free = s.getsockname()[1]
    check_address("::", free)  # the bind part of --host ::
    server = serve([str(tiny_log)], None, host="::1", port=0, block=False)
    try:
        port = server.get_port()
        assert f"priorlens inspector: http://[::1]:{port} " in capsys.readouterr().out
        socket.create_connection(("::1", port), timeout=5).close()
    finally:
        server.stop()
