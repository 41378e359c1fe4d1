"""Start franka-sim (FCI v10, an FR3 in MuJoCo) on loopback only, for flexpath's tests.

franka-sim's command line binds 0.0.0.0; here the server is built from Python with
host=127.0.0.1, and its UDP state socket (which the package leaves unbound, so the kernel
would bind it to all interfaces on the first send) is bound to 127.0.0.1 as well. The
real-robot communication and motion-limit enforcement are off: flexpath checks the command
stream itself, as libfranka's rules state them. Needs $FR3_MJCF (see make_mjcf.py).
Prints "flexpath-sim-ready" on stdout once the FCI port is bound.

With --tissue, the physics backend is tissue.TissueFrankaSim: a virtual tissue under a moving
skin plane pushes on the probe tip, and its force is published as O_F_ext_hat_K.

Faults on the robot link (issue 26), injected into the simulator's own UDP socket, seeded
(--fault-seed): --state-loss P drops each state datagram with probability P,
--state-jitter-ms J delays each by a uniform 0..J ms (which also reorders them),
--state-duplicate P sends a state twice, --command-loss P drops each command datagram the
client sends, --command-jitter-ms J delays each command by a uniform 0..J ms (so they arrive
late and out of order; the delayed datagram is sent back into the simulator's socket from a
helper socket on a timer thread, so the simulator's poll wakes for it),
--command-duplicate P delivers a command twice, --burst-loss-at S --burst-loss N drops N states in a row S seconds after the K-th
Move command of the session (--fault-move K, default 2: a `flexpath run` moves to the plan's
start first, then runs the plan), and --stall-at S --stall-ms N stops sending states for N ms
there (the simulator's state thread sleeps; its physics goes on). What was injected is printed on stderr as
"franka-sim fault: ..." lines.
"""

import argparse
import heapq
import random
import threading
import time

import logging
import socket as _socket
import sys
import types

import franka_sim.server.state_stream as state_stream
from franka_sim.franka_sim_server import FrankaSimServer


class _LoopbackSocketModule(types.ModuleType):
    def __getattr__(self, name):
        return getattr(_socket, name)


_FAULTS = None


class Faults:
    """What to do to the datagrams of the robot link (see the module documentation)."""

    def __init__(self, args):
        self.rng = random.Random(args.fault_seed)
        self.state_loss = args.state_loss
        self.jitter_s = args.state_jitter_ms * 1e-3
        self.duplicate = args.state_duplicate
        self.command_loss = args.command_loss
        self.command_jitter_s = args.command_jitter_ms * 1e-3
        self.command_duplicate = args.command_duplicate
        self.burst = (args.burst_loss_at, args.burst_loss) if args.burst_loss else None
        self.stall = (args.stall_at, args.stall_ms * 1e-3) if args.stall_ms else None
        self.counts = {"states": 0, "dropped": 0, "delayed": 0, "duplicated": 0,
                       "commands": 0, "commands dropped": 0, "commands delayed": 0,
                       "commands duplicated": 0, "burst dropped": 0, "stalls": 0}
        self.fault_move = args.fault_move
        self.moves = []
        self.last_report = time.monotonic()

    def since_fault_move(self, now):
        """Seconds since the K-th Move command (None before it)."""
        if len(self.moves) < self.fault_move:
            return None
        return now - self.moves[self.fault_move - 1]

    def any(self):
        return any([self.state_loss, self.jitter_s, self.duplicate, self.command_loss,
                    self.command_jitter_s, self.command_duplicate, self.burst, self.stall])

    def report(self, force=False):
        now = time.monotonic()
        if force or now - self.last_report >= 1.0:
            self.last_report = now
            print("franka-sim fault: " + ", ".join(f"{k} {v}" for k, v in self.counts.items()),
                  file=sys.stderr, flush=True)


class FaultySocket:
    """The simulator's UDP socket with the faults of `Faults` applied: states on sendto, the
    client's commands on recvfrom. Everything else is the socket's own."""

    def __init__(self, sock, faults):
        self._sock = sock
        self._faults = faults
        # Delayed states, sent by the sendto calls that come after they are due (one a
        # millisecond: the delays' resolution), earliest first.
        self._queue = []
        self._n = 0
        self._burst_from = None
        self._stalled = False
        # Delayed and duplicated commands: a timer thread sends them back into this socket
        # from a helper socket; recvfrom hands them on as the client's.
        self._client = None
        self._helper = None
        if faults.command_jitter_s or faults.command_duplicate:
            self._helper = _socket.socket(_socket.AF_INET, _socket.SOCK_DGRAM)
            self._helper.bind(("127.0.0.1", 0))
            self._helper_addr = self._helper.getsockname()
            self._resend = []
            self._resend_n = 0
            self._resend_cv = threading.Condition()
            threading.Thread(target=self._resender, daemon=True).start()

    def __getattr__(self, name):
        return getattr(self._sock, name)

    def _deliver(self, now):
        while self._queue and self._queue[0][0] <= now:
            _, _, data, addr = heapq.heappop(self._queue)
            self._sock.sendto(data, addr)

    def sendto(self, data, addr):
        f = self._faults
        now = time.monotonic()
        t = f.since_fault_move(now)
        f.counts["states"] += 1
        if f.stall and not self._stalled and t is not None and t >= f.stall[0]:
            self._stalled = True
            f.counts["stalls"] += 1
            print(f"franka-sim fault: stalling the state stream for {f.stall[1] * 1e3:.0f} ms "
                  f"at {t:.3f} s", file=sys.stderr, flush=True)
            time.sleep(f.stall[1])
        self._deliver(now)
        if f.burst and t is not None and t >= f.burst[0]:
            if self._burst_from is None:
                self._burst_from = f.counts["states"]
                print(f"franka-sim fault: dropping {f.burst[1]} states in a row at {t:.3f} s",
                      file=sys.stderr, flush=True)
            if f.counts["states"] < self._burst_from + f.burst[1]:
                f.counts["burst dropped"] += 1
                f.report()
                return len(data)
        f.report()
        if f.state_loss and f.rng.random() < f.state_loss:
            f.counts["dropped"] += 1
            return len(data)
        copies = 2 if f.duplicate and f.rng.random() < f.duplicate else 1
        if copies == 2:
            f.counts["duplicated"] += 1
        for _ in range(copies):
            if f.jitter_s:
                f.counts["delayed"] += 1
                self._n += 1
                heapq.heappush(self._queue,
                               (now + f.rng.uniform(0.0, f.jitter_s), self._n, data, addr))
            else:
                self._sock.sendto(data, addr)
        self._deliver(now)
        return len(data)

    def _resender(self):
        with self._resend_cv:
            while True:
                if not self._resend:
                    self._resend_cv.wait()
                    continue
                due, _, data = self._resend[0]
                wait = due - time.monotonic()
                if wait > 0:
                    self._resend_cv.wait(wait)
                    continue
                heapq.heappop(self._resend)
                try:
                    self._helper.sendto(data, self._sock.getsockname())
                except OSError:
                    return

    def _send_later(self, data, delay_s):
        with self._resend_cv:
            self._resend_n += 1
            heapq.heappush(self._resend, (time.monotonic() + delay_s, self._resend_n, data))
            self._resend_cv.notify()

    def recvfrom(self, n):
        f = self._faults
        while True:
            data, addr = self._sock.recvfrom(n)
            if self._helper is not None and addr == self._helper_addr:
                # A delayed or duplicated command coming back: the client's, as it was sent.
                return data, self._client
            self._client = addr
            f.counts["commands"] += 1
            if f.command_loss and f.rng.random() < f.command_loss:
                f.counts["commands dropped"] += 1
                # Too short: the simulator skips it as a malformed datagram.
                return b"", addr
            if f.command_duplicate and f.rng.random() < f.command_duplicate:
                f.counts["commands duplicated"] += 1
                self._send_later(data, f.rng.uniform(0.0, max(f.command_jitter_s, 1e-3)))
            if not f.command_jitter_s:
                return data, addr
            # Delayed: it comes back from the helper socket when due (within the jitter, so
            # this wait ends); meanwhile the next datagram is read.
            f.counts["commands delayed"] += 1
            self._send_later(data, f.rng.uniform(0.0, f.command_jitter_s))


def _socket_on_loopback(*args, **kwargs):
    sock = _socket.socket(*args, **kwargs)
    if sock.type == _socket.SOCK_DGRAM:
        sock.bind(("127.0.0.1", 0))
        if _FAULTS is not None:
            return FaultySocket(sock, _FAULTS)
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
    ap.add_argument("--fault-seed", type=int, default=26)
    ap.add_argument("--fault-move", type=int, default=2)
    ap.add_argument("--state-loss", type=float, default=0.0)
    ap.add_argument("--state-jitter-ms", type=float, default=0.0)
    ap.add_argument("--state-duplicate", type=float, default=0.0)
    ap.add_argument("--command-loss", type=float, default=0.0)
    ap.add_argument("--command-jitter-ms", type=float, default=0.0)
    ap.add_argument("--command-duplicate", type=float, default=0.0)
    ap.add_argument("--burst-loss-at", type=float, default=0.0)
    ap.add_argument("--burst-loss", type=int, default=0)
    ap.add_argument("--stall-at", type=float, default=0.0)
    ap.add_argument("--stall-ms", type=float, default=0.0)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    global _FAULTS
    faults = Faults(args)
    if faults.any():
        _FAULTS = faults
        # A dropped command shows there as a malformed datagram, each with a warning.
        logging.getLogger(state_stream.__name__).setLevel(logging.ERROR)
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
    if _FAULTS is not None:
        # The one-off faults are timed from a Move command (see the module documentation).
        handle_move = server.handle_move_command

        def handle_move_and_note(*a, **k):
            _FAULTS.moves.append(time.monotonic())
            return handle_move(*a, **k)

        server.handle_move_command = handle_move_and_note
    try:
        server.start()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()


if __name__ == "__main__":
    main()
