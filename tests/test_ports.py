"""hw_daemons.ports: whether the daemons could bind a port now."""

import socket

import zmq

from hw_daemons.ports import free_port, port_free


def _time_wait_on(port: int) -> None:
    """Leave a connection in TIME_WAIT on ``port``: the listening side closes first, as a daemon does."""
    with socket.socket() as listener:
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", port))
        listener.listen()
        client = socket.create_connection(("127.0.0.1", port))
        served, _ = listener.accept()
        served.close()                  # the daemon's end closes first: TIME_WAIT stays on ``port``
        client.recv(1)
        client.close()


def test_a_port_left_in_time_wait_by_stopped_daemons_counts_as_free_as_zeromq_can_bind_it():
    # A stopped demo's ports were reported as still bound now and then: the daemons had
    # closed their connections first, which leaves TIME_WAIT (60 s) on their own ports.
    # ZeroMQ binds with SO_REUSEADDR, so the next daemons start fine; port_free must agree.
    port = free_port()
    _time_wait_on(port)
    assert port_free(port)
    with zmq.Context() as ctx, ctx.socket(zmq.PUB) as pub:
        pub.bind(f"tcp://127.0.0.1:{port}")                 # what the next start does


def test_a_port_with_a_listener_is_not_free():
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        assert not port_free(listener.getsockname()[1])
