"""Type stubs of the compiled module ``flexpath._core`` (crates/flexpath-py)."""

from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

ArrayLike = npt.ArrayLike
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
Bools = npt.NDArray[np.bool_]

__version__: str
BUILTIN_ROBOTS: List[str]

class FlexpathError(ValueError):
    """An input flexpath cannot use, or a result it cannot give (the message says which and where)."""

class Robot:
    """A robot: a built-in name (``panda``, ``fr3``, ``iiwa7``, ``iiwa14``, ``med7``, ``med14``, ``xarm7``, ``gen3``)
    or the path of a robot file (``.toml`` or ``.json``)."""

    def __init__(self, name: str) -> None: ...
    @property
    def name(self) -> str: ...
    @property
    def param_name(self) -> Optional[str]:
        """``"q7"`` (Franka) or ``"psi"`` (KUKA arm angle); ``None`` without a closed-form IK."""
    @property
    def limits(self) -> Dict[str, F64]:
        """``q_min_rad``, ``q_max_rad``, ``qd_max_rad_s``, ``qdd_max_rad_s2``, ``qddd_max_rad_s3``."""
    def fk(self, q: ArrayLike) -> F64:
        """Flange pose in the base frame, ``(4, 4)``, of joint angles ``q`` ``(7,)`` (rad)."""
    def fk_tool(self, q: ArrayLike) -> F64:
        """Tool pose (the flange's for robots without a tool), ``(4, 4)``."""
    def fk_batch(self, Q: ArrayLike) -> F64:
        """Flange poses of ``Q`` ``(N, 7)``: ``(N, 4, 4)`` (the GIL is released)."""
    def jacobian(self, q: ArrayLike) -> F64:
        """Geometric Jacobian at the flange, ``(6, 7)``: linear rows first, base axes."""
    def param_of(self, q: ArrayLike) -> float:
        """The redundancy parameter (q7 or psi) of configuration ``q``, rad."""
    def branch_of(self, q: ArrayLike) -> str:
        """The IK branch label of ``q`` (``A-B+``; ``A-B+C+`` for KUKA arms)."""
    def ik(
        self,
        T: ArrayLike,
        q7: Optional[float] = None,
        param: Optional[float] = None,
        q1_ref: float = 0.0,
    ) -> List["IkSolution"]:
        """Every IK solution of the pose ``T`` ``(4, 4)`` within the joint limits at the
        redundancy parameter (``q7=`` for Franka, ``param=`` for any arm)."""

class IkSolution:
    """One IK solution."""

    @property
    def q(self) -> F64:
        """Joint angles, rad, ``(7,)``."""
    @property
    def branch(self) -> str: ...
    @property
    def branch_id(self) -> int: ...
    @property
    def flags(self) -> List[str]:
        """Set flags: ``clamped``, ``shoulder_singular``, ``near_shoulder``, ``near_wrist``, ``near_elbow``."""
    @property
    def singularity_factors(self) -> Tuple[float, float, float]:
        """(shoulder, wrist, elbow)."""

class Path:
    """A Cartesian path: sampled target poses with their offset normals."""

    @staticmethod
    def paper_circle(
        tmax: float = 10.0,
        dt: float = 0.01,
        center: Optional[Tuple[float, float, float]] = None,
        probe_turns: float = 1.0,
    ) -> "Path": ...
    @staticmethod
    def from_file(file: str) -> "Path":
        """A CSV path file, or JSON by the ``.json`` extension."""
    @staticmethod
    def from_csv(file: str) -> "Path":
        """A CSV path file ``t,x,y,z,qw,qx,qy,qz[,nx,ny,nz]``."""
    @staticmethod
    def from_arrays(t: ArrayLike, poses: ArrayLike, normals: Optional[ArrayLike] = None) -> "Path":
        """Times ``(N,)`` (multiples of 1 ms, increasing), poses ``(N, 4, 4)``, normals ``(N, 3)``
        (default: each pose's z axis)."""
    def __len__(self) -> int: ...
    @property
    def duration_s(self) -> float: ...
    @property
    def t(self) -> F64: ...
    @property
    def poses(self) -> F64: ...
    @property
    def normals(self) -> F64: ...

class Plan:
    """A plan: the guaranteed step ``d`` and the policy over its nodes."""

    @property
    def d(self) -> int:
        """Offset changes of up to ``d`` offset steps per sampling step can always be followed."""
    @property
    def d_max(self) -> int: ...
    @property
    def robot(self) -> Robot: ...
    @property
    def path(self) -> Path: ...
    @property
    def n_points(self) -> int: ...
    @property
    def dt_s(self) -> float: ...
    @property
    def offsets_m(self) -> F64:
        """The grid's offsets, metres, ``(2o + 1,)``."""
    @property
    def param_values_rad(self) -> F64: ...
    @property
    def start_q(self) -> F64: ...
    @property
    def summary(self) -> Dict[str, Any]:
        """The keys of ``flexpath plan --json`` (``stats`` and ``ik_ratio`` for plans made here)."""
    def nodes(self) -> Dict[str, Any]:
        """Kept nodes: ``q`` ``(K, 7)``, ``point``, ``offset_index``, ``param_index``, ``branch``,
        ``l`` ``(K,)``, ``next`` ``(K, 2d + 1)`` (-1: none), ``start``."""
    def save(self, file: str) -> None:
        """Writes the plan file (``flexpath verify`` reads it)."""
    def to_mcap(self, file: str) -> None:
        """Writes the MCAP file of ``flexpath mcap PLAN`` (ROS 2 messages: the zero-offset
        policy as a JointTrajectory and replayed as joint states and /tf, the path, markers)."""
    def export(self) -> Dict[str, Any]:
        """The JSON export of ``flexpath plan --export-json``."""
    def verify(self) -> Dict[str, Any]:
        """Checks the plan independently of the planner; raises ``FlexpathError`` naming the
        first violation. Ctrl-C stops it (``KeyboardInterrupt``)."""
    def executor(
        self,
        compensator: str = "paper",
        interpolation: str = "manifold",
        q7_filter: float = 0.15,
        limit_use: float = 0.9,
        ramp_limit_use: float = 0.04,
        ramp_max_s: float = 0.95,
        guard: bool = True,
        force: Union[bool, Dict[str, float], None] = None,
        guard_strict: bool = False,
        scene: Optional[str] = None,
        clearance: Optional[float] = None,
    ) -> "Executor":
        """A step-by-step executor. ``force``: True, or a dict of ``force_*`` settings (the
        keywords of :func:`flexpath.simulate`), makes it follow a contact force given to each
        :meth:`Executor.step` instead of offsets. ``guard``: the clearance guard of a plan made
        with a scene or self-collision; ``guard_strict``: its strict form (``--guard-strict``).
        ``scene``: guard the run among another scene file (at the plan's clearance, or
        ``clearance`` in metres), every node and edge of the plan checked against it first."""
    def offsets(
        self,
        kind: str = "zero",
        *,
        amplitude: float = 0.01,
        period: float = 4.0,
        step: Optional[int] = None,
        step_mm: float = 0.5,
        seed: int = 1,
    ) -> Union[F64, npt.NDArray[np.int32]]:
        """A precomputed offset sequence, entry ``i`` for sampling point ``i + 1``."""

class Run:
    """What a simulation did: every 1 ms cycle (the rows of ``sim.csv``) and its summary.

    The rows live in a temporary file (about 500 bytes a cycle), not in memory: each array
    is read from it when asked for (keep the array rather than asking again in a loop)."""

    def __len__(self) -> int: ...
    @property
    def t(self) -> F64: ...
    @property
    def q(self) -> F64: ...
    @property
    def qd(self) -> F64: ...
    @property
    def qdd(self) -> F64: ...
    @property
    def qddd(self) -> F64: ...
    @property
    def q_ref(self) -> F64: ...
    @property
    def q_measured(self) -> F64: ...
    @property
    def error(self) -> F64:
        """Distance of the commanded target from where it should be, metres."""
    @property
    def path_distance(self) -> F64: ...
    @property
    def position(self) -> F64: ...
    @property
    def expected(self) -> F64: ...
    @property
    def s(self) -> F64: ...
    @property
    def rate(self) -> F64: ...
    @property
    def offset_m(self) -> F64: ...
    @property
    def force_n(self) -> F64:
        """Force following: the measured normal force (tared), N (NaN otherwise)."""
    @property
    def force_true_n(self) -> F64:
        """Simulated tissue: the tissue law's force, N (NaN otherwise)."""
    @property
    def force_target_n(self) -> F64: ...
    @property
    def surface_m(self) -> F64:
        """Simulated tissue: where the undeformed skin lies along the normal, m."""
    @property
    def contact(self) -> npt.NDArray[np.bool_]: ...
    @property
    def point(self) -> I64: ...
    @property
    def offset_index(self) -> I64: ...
    @property
    def clamped(self) -> Bools: ...
    @property
    def held(self) -> Bools: ...
    @property
    def violation(self) -> Bools: ...
    @property
    def columns(self) -> List[str]:
        """The header of ``sim.csv``."""
    @property
    def table(self) -> F64:
        """Every column of ``sim.csv``, unrounded, ``(N, 66)``."""
    @property
    def finished(self) -> bool: ...
    @property
    def stop_reason(self) -> str: ...
    @property
    def summary(self) -> Dict[str, Any]:
        """``summary.json`` of ``flexpath simulate``."""
    def to_csv(self, file: str) -> None:
        """Writes ``sim.csv`` byte for byte as ``flexpath simulate``."""
    def to_mcap(self, file: str) -> None:
        """Writes ``run.mcap`` as ``flexpath simulate --mcap`` (ROS 2 messages for Foxglove,
        rerun and ``ros2 bag play``)."""

class Executor:
    """The 1 kHz loop of ``simulate`` and ``flexpath run``, one cycle per :meth:`step`."""

    def step(
        self,
        offset_m: Optional[float] = None,
        offset_index: Optional[int] = None,
        q_measured: Optional[ArrayLike] = None,
        force_n: Optional[float] = None,
        wrench: Optional[Sequence[float]] = None,
    ) -> "Command":
        """One 1 ms cycle with the offset for the next sampling point (neither: hold); with
        force following (``Plan.executor(force=...)``) this cycle's normal force ``force_n``
        (N, pressing positive, tared) or the robot's ``wrench`` (``O_F_ext_hat_K``) instead."""
    @property
    def force_stop(self) -> Optional[str]:
        """Force following: why the loop asks for a stop, or None."""
    def request_stop(self) -> None:
        """A stop along the path: keep stepping until ``done``."""
    @property
    def point(self) -> int: ...
    @property
    def cycle(self) -> int: ...
    @property
    def start_q(self) -> F64: ...
    @property
    def done(self) -> bool: ...
    @property
    def clamps(self) -> int: ...
    @property
    def holds(self) -> int: ...

class Command:
    """One cycle's command."""

    @property
    def q(self) -> F64: ...
    @property
    def qd(self) -> F64: ...
    @property
    def qdd(self) -> F64: ...
    @property
    def qddd(self) -> F64: ...
    @property
    def q_ref(self) -> F64: ...
    @property
    def t(self) -> float: ...
    @property
    def s(self) -> float: ...
    @property
    def rate(self) -> float: ...
    @property
    def point(self) -> int: ...
    @property
    def offset_index(self) -> int: ...
    @property
    def offset_m(self) -> float: ...
    @property
    def force_n(self) -> float: ...
    @property
    def contact(self) -> bool: ...
    @property
    def clamped(self) -> bool: ...
    @property
    def held(self) -> bool: ...
    @property
    def violation(self) -> bool: ...
    @property
    def done(self) -> bool: ...

def plan(robot: Union[Robot, str], path: Union[str, Path, None] = None, **kwargs: Any) -> Plan: ...
def load_plan(file: str) -> Plan: ...
def open_plan(file: str) -> Plan: ...
def verify_file(file: str) -> Dict[str, Any]: ...
def simulate(plan: Plan, offsets: Any = None, **kwargs: Any) -> Run: ...
