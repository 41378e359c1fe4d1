"""Start franka-sim (FCI v10, an FR3 in MuJoCo) on loopback only, for flexpath's tests.

franka-sim's command line binds 0.0.0.0; here the server is built from Python with
host=127.0.0.1, and its UDP state socket (which the package leaves unbound, so the kernel
would bind it to all interfaces on the first send) is bound to 127.0.0.1 as well. The
real-robot communication and motion-limit enforcement are off: flexpath checks the command
stream itself, as libfranka's rules state them. Needs $FR3_MJCF (see make_mjcf.py).
Prints "flexpath-sim-ready" on stdout once the FCI port is bound.

With --tissue, the physics backend is tissue.TissueFrankaSim: a virtual tissue under a moving
skin plane pushes on the probe tip, and its force is published as O_F_ext_hat_K.
"""

import argparse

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


def floats(text):
    return [float(v) for v in text.split(",")]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tissue", help="k=N_PER_M[,b=NS_PER_M][,model=linear|kv|hc]")
    ap.add_argument("--surface", default="still", help="still | sine:AMPLITUDE_M,PERIOD_S")
    ap.add_argument("--plane", type=floats, default=[0.6, 0.0, 0.1, 0.0, 0.0, -1.0],
                    help="PX,PY,PZ,NX,NY,NZ: the still skin's point and normal (into the tissue)")
    ap.add_argument("--tip-z", type=float, default=0.107,
                    help="the probe tip's distance from the link7 frame along its z, m")
    ap.add_argument("--bias", type=floats, default=[1.40, -0.37, 1.72],
                    help="FX,FY,FZ added to the published force (what a tare removes)")
    ap.add_argument("--udp-force", type=int,
                    help="also send the normal force (+0.8 N) as force datagrams to this port")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    shim = _LoopbackSocketModule("socket")
    shim.socket = _socket_on_loopback
    state_stream.socket = shim
    physics_sim = None
    if args.tissue:
        sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
        from tissue import TissueFrankaSim

        physics_sim = TissueFrankaSim(
            args.tissue,
            args.surface,
            args.plane[:3],
            args.plane[3:],
            args.tip_z,
            args.bias,
            udp_force=args.udp_force,
        )
    server = FrankaSimServer(
        host="127.0.0.1",
        physics_sim=physics_sim,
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
