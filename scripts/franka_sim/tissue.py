"""A virtual tissue for franka-sim, for flexpath's force-following test (shared/FORCE.md).

A MujocoFrankaSim whose physics step adds the tissue's force at the probe tip: after the
parent's control torques, the tip's depth below a moving skin plane is computed, the tissue
law's force is applied to link7 at the tip (mujoco.mj_applyFT into qfrc_applied), and the
force acting on the robot is published as O_F_ext_hat_K (base frame, plus a constant bias that
flexpath's tare must remove), as the FCI would report its estimate. With `udp_force`, the normal
force (plus a sensor offset) also goes out every step as a force datagram (flexpath's `FPF1`,
see flexpath_rt::udp) to 127.0.0.1:PORT, as an external force sensor on the probe would send it.

The skin is the plane through PLANE_POINT with normal PLANE_NORMAL (the path normal: the probe
axis pointing into the tissue), moved along that normal by the surface law; depth = (tip -
point) . normal - surface(t). Laws as flexpath's (`--tissue k=...,b=...,model=linear|kv|hc`,
`--surface still|sine:A,P`), written again here because the backend is Python.
"""

import socket
import struct
import time

import numpy as np
import mujoco

from franka_sim.mujoco_franka_sim import MujocoFrankaSim


def parse_tissue(text):
    vals = dict(part.split("=", 1) for part in text.split(",") if part)
    k = float(vals["k"])
    b = float(vals.get("b", 0.0))
    model = vals.get("model", "kv" if b > 0 else "linear")
    if not k > 0 or b < 0 or model not in ("linear", "kv", "hc"):
        raise ValueError(f"bad tissue {text!r}")
    return model, k, b


def parse_surface(text):
    if text == "still":
        return lambda t: 0.0
    kind, _, args = text.partition(":")
    if kind == "sine":
        a, p = (float(v) for v in args.split(","))
        return lambda t: a * np.sin(2 * np.pi * t / p)
    raise ValueError(f"bad surface {text!r}")


class TissueFrankaSim(MujocoFrankaSim):
    def __init__(self, tissue, surface, plane_point, plane_normal, tip_z_m, bias_n,
                 udp_force=None, udp_offset_n=0.8, **kw):
        super().__init__(**kw)
        self.law, self.k, self.b = parse_tissue(tissue)
        self.surface = parse_surface(surface)
        self.point = np.asarray(plane_point, dtype=float)
        n = np.asarray(plane_normal, dtype=float)
        self.normal = n / np.linalg.norm(n)
        self.tip_z = float(tip_z_m)
        self.bias = np.asarray(bias_n, dtype=float)
        self.depth_prev = None
        self.force_n = 0.0
        self.t0 = None
        self.udp = None
        if udp_force:
            self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.udp.bind(("127.0.0.1", 0))
            self.udp_to = ("127.0.0.1", int(udp_force))
            self.udp_offset = float(udp_offset_n)
            self.udp_seq = 0

    def _tissue_force(self, depth, rate):
        if depth <= 0.0:
            return 0.0
        if self.law == "linear":
            f = self.k * depth
        elif self.law == "kv":
            f = self.k * depth + self.b * rate
        else:
            p = depth**1.5
            f = self.k * p + self.b * p * rate
        return max(0.0, f)

    def _apply_control(self):
        super()._apply_control()
        if self.t0 is None:
            self.t0 = self.data.time
        body = self.ee_body_id
        rot = self.data.xmat[body].reshape(3, 3)
        tip = self.data.xpos[body] + rot @ np.array([0.0, 0.0, self.tip_z])
        depth = float((tip - self.point) @ self.normal) - self.surface(self.data.time - self.t0)
        prev = depth if self.depth_prev is None else self.depth_prev
        rate = (depth - prev) / self.model.opt.timestep
        self.depth_prev = depth
        self.force_n = self._tissue_force(depth, rate)
        if self.force_n > 0.0:
            # The tissue pushes the probe back along -normal.
            mujoco.mj_applyFT(
                self.model,
                self.data,
                -self.force_n * self.normal,
                np.zeros(3),
                tip,
                body,
                self.data.qfrc_applied,
            )

    def _read_and_publish_state(self):
        super()._read_and_publish_state()
        f = -self.force_n * self.normal + self.bias
        # Rebind a whole new dict (the network threads read the reference).
        self._state_snapshot = {
            **self._state_snapshot,
            "O_F_ext_hat_K": [float(f[0]), float(f[1]), float(f[2]), 0.0, 0.0, 0.0],
        }
        if self.udp is not None:
            self.udp_seq += 1
            datagram = struct.pack(
                "<4sIQQd", b"FPF1", 0, self.udp_seq, time.time_ns(), self.force_n + self.udp_offset
            )
            try:
                self.udp.sendto(datagram, self.udp_to)
            except OSError:
                pass  # nobody listening yet
