"""The fault-injection proxy: each fault does what its schedule says, on real loopback UDP."""

from __future__ import annotations

import json
import socket
import subprocess
import time

import pytest

from quadpayload.bridge.tools.proxy import (
    FaultProxy,
    FaultSpec,
    ProxyError,
    corrupt_bytes,
    fault_schedule,
    parse_address,
)
from tests.bridge_harness import cli, free_udp_port

N = 200


def _udp(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.settimeout(0.5)
    return s


def _recv_all(sock: socket.socket, quiet_s: float = 0.25, limit_s: float = 10.0) -> list[bytes]:
    """Everything arriving until ``quiet_s`` passes without a datagram (at most ``limit_s``)."""
    out, end = [], time.monotonic() + limit_s
    sock.settimeout(quiet_s)
    while time.monotonic() < end:
        try:
            out.append(sock.recv(65536))
        except TimeoutError:
            break
    return out


def _send_numbered(sock: socket.socket, dest: tuple[str, int], n: int, gap_s: float = 0.0005):
    for i in range(n):
        sock.sendto(i.to_bytes(4, "big") + b"payload", dest)
        time.sleep(gap_s)


def _expected_order(spec: FaultSpec, direction: str, n: int) -> list[int]:
    """Delivery order the schedule implies for datagrams sent faster than the hold limit."""
    out, held = [], None
    for i, f in enumerate(fault_schedule(spec, direction, n)):
        if f.lost:
            continue
        if f.held and held is None:
            held = i
            continue
        out += [i] * f.copies
        if held is not None:
            out.append(held)
            held = None
    if held is not None:
        out.append(held)
    return out


@pytest.fixture
def pair():
    """A client socket and a server socket, the proxy to be put between them."""
    client, server = _udp(), _udp()
    try:
        yield client, server
    finally:
        client.close()
        server.close()


def _proxy(server: socket.socket, spec: FaultSpec, duration_s: float = 30.0) -> FaultProxy:
    return FaultProxy(("127.0.0.1", 0), server.getsockname(), spec, duration_s=duration_s)


def test_without_faults_every_datagram_arrives_in_order_both_ways(pair):
    client, server = pair
    with _proxy(server, FaultSpec()) as p:
        _send_numbered(client, p.listen_address, N)
        got = _recv_all(server)
        assert [int.from_bytes(d[:4], "big") for d in got] == list(range(N))
        # replies go back to the client's address through the proxy's forward-side port
        for i in range(20):
            server.sendto(b"reply%d" % i, p.forward_side_address)
        back = _recv_all(client)
    assert back == [b"reply%d" % i for i in range(20)]
    assert p.stats.up.received == p.stats.up.delivered == N
    assert p.stats.down.received == p.stats.down.delivered == 20


def test_loss_duplicate_reorder_follow_the_seeded_schedule(pair):
    client, server = pair
    spec = FaultSpec(loss=0.2, duplicate=0.1, reorder=0.1, seed=7)
    with _proxy(server, spec) as p:
        _send_numbered(client, p.listen_address, N)
        got = [int.from_bytes(d[:4], "big") for d in _recv_all(server)]
    sched = fault_schedule(spec, "up", N)
    assert got == _expected_order(spec, "up", N)
    assert p.stats.up.lost == sum(f.lost for f in sched) > 0
    assert p.stats.up.duplicated == sum(f.copies == 2 and not f.lost for f in sched) > 0
    assert p.stats.up.reordered > 0
    assert got != sorted(got)  # something did arrive out of order


def test_the_schedule_depends_on_seed_and_direction_only():
    a = fault_schedule(FaultSpec(loss=0.3, jitter_s=0.01, seed=1), "up", 500)
    b = fault_schedule(FaultSpec(loss=0.3, jitter_s=0.01, seed=1), "up", 500)
    c = fault_schedule(FaultSpec(loss=0.3, jitter_s=0.01, seed=2), "up", 500)
    d = fault_schedule(FaultSpec(loss=0.3, jitter_s=0.01, seed=1), "down", 500)
    assert a == b and a != c and a != d
    assert 0.22 < sum(f.lost for f in a) / 500 < 0.38
    assert all(0.0 <= f.delays_s[0] <= 0.01 for f in a)


def test_corruption_flips_exactly_one_bit_where_the_schedule_says(pair):
    client, server = pair
    spec = FaultSpec(corrupt=0.5, seed=3)
    payloads = [bytes([i]) * 40 for i in range(60)]
    with _proxy(server, spec) as p:
        for data in payloads:
            client.sendto(data, p.listen_address)
            time.sleep(0.0005)
        got = _recv_all(server)
    sched = fault_schedule(spec, "up", len(payloads))
    assert len(got) == len(payloads)
    for sent, recv, f in zip(payloads, got, sched, strict=True):
        if f.corrupt_at is None:
            assert recv == sent
        else:
            assert recv == corrupt_bytes(sent, f.corrupt_at, f.corrupt_bit)
            diff = int.from_bytes(sent, "big") ^ int.from_bytes(recv, "big")
            assert bin(diff).count("1") == 1
    assert p.stats.up.corrupted == sum(f.corrupt_at is not None for f in sched) > 0


def test_delay_and_jitter_hold_each_datagram_at_least_its_scheduled_time(pair):
    client, server = pair
    spec = FaultSpec(delay_s=0.03, jitter_s=0.02, seed=5)
    scheduled = [f.delays_s[0] for f in fault_schedule(spec, "up", 30)]
    # The schedule: delay + U(0, jitter) each, and the jitter is there.
    assert all(0.03 <= d <= 0.05 for d in scheduled)
    assert max(scheduled) - min(scheduled) > 0.01
    lat = []
    with _proxy(server, spec) as p:
        for i in range(30):
            t0 = time.monotonic()
            client.sendto(b"%d" % i, p.listen_address)
            server.settimeout(5.0)
            assert server.recv(100) == b"%d" % i
            lat.append(time.monotonic() - t0)
    # Never released before its scheduled time (arrival at the proxy follows t0). How late
    # it may leave on a loaded machine is a benchmark's figure (benchmarks/proxy_delay.py),
    # not this test's.
    early = [(i, lat[i], d) for i, d in enumerate(scheduled) if lat[i] < d]
    assert not early, f"released early: {early}"


def test_cut_after_drops_everything_both_ways(pair):
    client, server = pair
    with _proxy(server, FaultSpec(cut_after_s=0.3)) as p:
        client.sendto(b"before", p.listen_address)
        assert _recv_all(server, 0.1) == [b"before"]
        time.sleep(0.35)
        client.sendto(b"after", p.listen_address)
        server.sendto(b"reply", p.forward_side_address)
        assert _recv_all(server, 0.3) == [] and _recv_all(client, 0.3) == []
    assert p.stats.up.cut == 1 and p.stats.down.cut == 1


def test_cut_and_restore_on_demand(pair):
    client, server = pair
    with _proxy(server, FaultSpec()) as p:
        p.cut()
        client.sendto(b"lost", p.listen_address)
        assert _recv_all(server, 0.3) == []
        p.restore()
        client.sendto(b"kept", p.listen_address)
        assert _recv_all(server, 0.3) == [b"kept"]


def test_the_proxy_stops_by_itself_after_its_duration(pair):
    _, server = pair
    t0 = time.monotonic()
    p = _proxy(server, FaultSpec(), duration_s=0.3).start()
    p._thread.join(10.0)  # a bound on the wait, not a speed goal
    assert not p._thread.is_alive()
    assert time.monotonic() - t0 >= 0.3  # not before its duration
    p.stop()


def test_the_proxy_listens_on_loopback_unless_asked(pair):
    _, server = pair
    with _proxy(server, FaultSpec()) as p:
        assert p.listen_address[0] == "127.0.0.1"
        assert p.forward_side_address[0] == "127.0.0.1"


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"loss": 1.5}, "--loss must be a probability"),
        ({"corrupt": float("nan")}, "--corrupt must be a probability"),
        ({"delay_s": -0.01}, "delay_s must be within"),
        ({"jitter_s": float("inf")}, "jitter_s must be within"),
        ({"cut_after_s": -1.0}, "--cut-after must be"),
    ],
)
def test_bad_fault_specifications_are_refused(kwargs, fragment):
    with pytest.raises(ProxyError, match=fragment):
        FaultSpec(**kwargs)


@pytest.mark.parametrize("text", ["14540", "host:", ":14540", "h:99999", "h:port"])
def test_bad_addresses_are_refused(text):
    with pytest.raises(ProxyError, match="expected HOST:PORT"):
        parse_address(text, "--listen")


def test_a_busy_listen_port_is_a_clear_error(pair):
    client, server = pair
    with pytest.raises(ProxyError, match="--listen 127.0.0.1:.*in use"):
        FaultProxy(client.getsockname(), server.getsockname())


def test_cli_proxy_relays_with_loss_and_reports_its_counters(tmp_path, pair):
    client, server = pair
    port = free_udp_port()
    stats = tmp_path / "stats.json"
    proc = subprocess.Popen(
        cli("proxy", "--listen", f"127.0.0.1:{port}", "--forward",
            f"127.0.0.1:{server.getsockname()[1]}", "--loss", "0.25", "--seed", "11",
            "--duration", "4", "--stats-json", str(stats)),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        # Ready when it says where it listens (its socket is bound by then).
        ready = proc.stderr.readline()
        assert ready.startswith(f"quadpayload proxy: 127.0.0.1:{port} ->"), ready
        _send_numbered(client, ("127.0.0.1", port), N)
        got = [int.from_bytes(d[:4], "big") for d in _recv_all(server)]
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert got == _expected_order(FaultSpec(loss=0.25, seed=11), "up", N)
    counters = json.loads(stats.read_text())
    assert counters["up"]["received"] == N and counters["up"]["lost"] == N - len(got)
    assert "received" in out and "lost" in out
