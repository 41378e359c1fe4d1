"""Start franka-sim (FCI v10, an FR3 in MuJoCo) on loopback only, for flexpath's tests.

franka-sim's command line binds 0.0.0.0; here the server is built from Python with
host=127.0.0.1, and its UDP state socket (which the package leaves unbound, so the kernel
would bind it to all interfaces on the first send) is bound to 127.0.0.1 as well. The
real-robot communication and motion-limit enforcement are off: flexpath checks the command
stream itself, as libfranka's rules state them. Needs $FR3_MJCF (see make_mjcf.py).
Prints "flexpath-sim-ready" on stdout once the FCI port is bound.
"""

import logging
import socket as _socket
import sys
import types

import franka_sim.server.state_stream as state_stream
from franka_sim.franka_sim_server import FrankaSimServer


class _LoopbackSocketModule(types.ModuleType):
    def __getattr__(self, name):
        return getattr(_socket, name)


def _socket_on_loopback(*args, **kwargs):
    sock = _socket.socket(*args, **kwargs)
    if sock.type == _socket.SOCK_DGRAM:
        sock.bind(("127.0.0.1", 0))
    return sock


def main() -> None:
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    shim = _LoopbackSocketModule("socket")
    shim.socket = _socket_on_loopback
    state_stream.socket = shim
    server = FrankaSimServer(
        host="127.0.0.1",
        enable_gripper=False,
        enforce_comm_constraints=False,
        enforce_motion_limits=False,
    )
    # Report readiness once start() has bound the FCI port (a client that connects then
    # waits in the listen backlog while the physics initializes).
    bind = server._bind_listener

    def bind_and_report():
        bind()
        print("flexpath-sim-ready", flush=True)

    server._bind_listener = bind_and_report
    try:
        server.start()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()


if __name__ == "__main__":
    main()
