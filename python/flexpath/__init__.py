"""flexpath: redundant robot arms along a Cartesian path shifted in real time along its normal.

Offline, :func:`plan` samples the closed-form IK over a grid (path point x redundancy
parameter x offset) and a dynamic program finds the largest per-step offset change ``d`` the
arm can *always* follow within its joint position and velocity limits. Online, an
:class:`Executor` turns each newly read offset into the next joint command in O(1), and a
motion-compensation stage keeps acceleration and jerk within the limits.

Everything here is a thin layer over the Rust crates (``flexpath._core``): the same code as
the ``flexpath`` command-line tool, with numpy arrays in and out.

>>> import flexpath
>>> robot = flexpath.Robot("panda")
>>> T = robot.fk([0, 0, 0, -1.5, 0, 1.5, 0.7])
>>> T.shape
(4, 4)
"""

from __future__ import annotations

import os
import sys
from typing import Callable, Optional, Sequence, Tuple, Union

import numpy as np

from . import _core
from ._core import (
    BUILTIN_ROBOTS,
    Command,
    Executor,
    FlexpathError,
    IkSolution,
    Path,
    Plan,
    Robot,
    Run,
    __version__,
)

__all__ = [
    "BUILTIN_ROBOTS",
    "Command",
    "Executor",
    "FlexpathError",
    "IkSolution",
    "Path",
    "Plan",
    "Robot",
    "Run",
    "__version__",
    "load_plan",
    "plan",
    "simulate",
    "verify_file",
    "open_plan",
]

PathLike = Union[str, "os.PathLike[str]"]
ProgressCallback = Callable[[str, int, int], None]


def _stderr_progress(stage: str, done: int, total: int) -> None:
    """A one-line progress report on stderr (``progress=True``)."""
    width = 30
    filled = width * done // total if total else width
    sys.stderr.write(
        f"\r{stage:>28} [{'=' * filled}{' ' * (width - filled)}] {done}/{total} points"
    )
    if done >= total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def plan(
    robot: Union[Robot, str],
    path: Union[str, "os.PathLike[str]", Path, None] = "paper-circle",
    *,
    dt: float = 0.01,
    q7_samples: Optional[int] = None,
    samples: Optional[int] = None,
    offset_range: Tuple[float, float] = (-0.02, 0.02),
    offset_steps: int = 10,
    branches: str = "all",
    branch: str = "A-B+C+",
    singularity_threshold: float = 0.05,
    braking_margins: bool = True,
    velocity_scale: float = 1.0,
    policy: str = "min-motion",
    start_q: Optional[Sequence[float]] = None,
    tmax: float = 10.0,
    circle_center: Optional[Tuple[float, float, float]] = None,
    probe_turns: float = 1.0,
    scene: Optional[PathLike] = None,
    clearance: float = 0.03,
    self_collision: bool = True,
    tube: float = 0.002,
    max_memory_mib: int = 512,
    progress: Union[bool, ProgressCallback, None] = None,
) -> Plan:
    """Plan ``path`` for ``robot``: ``flexpath plan`` with the same options and defaults.

    Args:
        robot: a :class:`Robot`, a built-in name (see ``BUILTIN_ROBOTS``) or a robot file.
        path: ``"paper-circle"`` (shaped by ``tmax``, ``circle_center``, ``probe_turns``), a
            path file (CSV, or JSON by its extension), or a :class:`Path`.
        dt: sampling interval, seconds (a whole number of milliseconds).
        q7_samples / samples: samples of the redundancy parameter (q7 for the Franka arms,
            the arm angle psi for the KUKA arms); 360 by default.
        offset_range: the offset range ``(ymin, ymax)``, metres.
        offset_steps: ``o``, offset steps on each side of 0.
        branches: ``"all"`` IK branches, or ``"single"`` (the one named by ``branch``).
        singularity_threshold: nodes closer to a singularity are dropped.
        braking_margins: keep every node able to brake to rest within the limits.
        velocity_scale: fraction of the velocity limits the plan may use.
        policy: ``"min-motion"``, ``"max-l"`` or ``"smooth-q7"``.
        start_q: start at the node nearest this configuration (rad).
        scene: a scene file (bed, patient, ...); self-collision is checked for robots with
            collision geometry unless ``self_collision=False``.
        clearance: distance kept from the scene, metres.
        tube: the joint-space tube every certified edge keeps free, rad.
        max_memory_mib: memory for the backward pass's finished layers (the rest goes to a
            temporary file; the plan is the same whatever the budget).
        progress: ``True`` for a progress line on stderr, or ``callable(stage, done, total)``.

    Raises:
        FlexpathError: bad options, or no plan exists (the message names the path point).
        OSError: a file cannot be read.
        KeyboardInterrupt: Ctrl-C (planning stops at the next sampling point).
    """
    callback = _stderr_progress if progress is True else (progress or None)
    return _core.plan(
        robot,
        None if path is None else (path if isinstance(path, Path) else os.fspath(path)),
        dt=dt,
        q7_samples=q7_samples,
        samples=samples,
        offset_range=offset_range,
        offset_steps=offset_steps,
        branches=branches,
        branch=branch,
        singularity_threshold=singularity_threshold,
        braking_margins=braking_margins,
        velocity_scale=velocity_scale,
        policy=policy,
        start_q=None if start_q is None else np.asarray(start_q, dtype=float),
        tmax=tmax,
        circle_center=circle_center,
        probe_turns=probe_turns,
        scene=None if scene is None else os.fspath(scene),
        clearance=clearance,
        self_collision=self_collision,
        tube=tube,
        max_memory_mib=max_memory_mib,
        progress=callback,
    )


def load_plan(file: PathLike) -> Plan:
    """Read a plan file (written by ``flexpath plan`` or :meth:`Plan.save`).

    Raises:
        FlexpathError: the file is not a plan, is corrupt (checksum) or of another version.
        OSError: it cannot be read.
    """
    return _core.load_plan(os.fspath(file))


def open_plan(file: PathLike) -> Plan:
    """Open a plan file to be read through a window of layers, as ``flexpath simulate`` reads
    it: the file is checked once (as :func:`load_plan` checks it), then :func:`simulate` and
    :meth:`Plan.executor` read its nodes a few seconds of path ahead of the executor, so the
    plan's memory does not grow with its length. Everything but :meth:`Plan.nodes`,
    :meth:`Plan.export` and :meth:`Plan.save` (which need the whole plan: use
    :func:`load_plan`) works as for a loaded plan, and :meth:`Plan.verify` reads the file a
    block at a time. The window follows one executor at a time.

    Raises:
        FlexpathError: the file is not a plan, is corrupt (checksum) or of another version.
        OSError: it cannot be read.
    """
    return _core.open_plan(os.fspath(file))


def verify_file(file: PathLike) -> dict:
    """Check a plan file as ``flexpath verify`` does, without loading it: the file is read a
    block at a time, so its memory does not grow with the plan (``load_plan(file).verify()``
    holds the whole plan). Returns the report as a dict.

    Raises:
        FlexpathError: the first violation, or the file is not a plan, is corrupt or of
            another version.
        OSError: it cannot be read.
        KeyboardInterrupt: Ctrl-C stopped the check.
    """
    return _core.verify_file(os.fspath(file))


def simulate(
    plan: Plan,
    offsets: Union[str, "os.PathLike[str]", np.ndarray, Sequence[float]] = "zero",
    *,
    amplitude: float = 0.01,
    period: float = 4.0,
    step: Optional[int] = None,
    step_mm: float = 0.5,
    seed: int = 1,
    compensator: str = "paper",
    interpolation: str = "manifold",
    q7_filter: float = 0.15,
    limit_use: float = 0.9,
    ramp_limit_use: float = 0.04,
    ramp_max_s: float = 0.95,
    stop_at: Optional[float] = None,
    tissue: str = "k=1000,b=10",
    surface: str = "still",
    force_noise: float = 0.0,
    force_bias: Sequence[float] = (1.40, -0.37, 1.72),
    servo_lag: float = 0.003,
    arm_stiffness: float = 7300.0,
    force_target: Optional[float] = None,
    force_max: Optional[float] = None,
    force_contact: Optional[float] = None,
    force_sign: Optional[float] = None,
    force_bandwidth: Optional[float] = None,
    force_integral: Optional[float] = None,
    force_stiffness_init: Optional[float] = None,
    force_approach: Optional[float] = None,
    force_probe: Optional[float] = None,
    force_timeout_ms: Optional[float] = None,
    guard_strict: bool = False,
    scene: Union[str, "os.PathLike[str]", None] = None,
    clearance: Optional[float] = None,
) -> Run:
    """Simulate ``plan`` at 1 kHz against a robot that follows the commands exactly
    (``flexpath simulate`` with the same options and defaults).

    Args:
        offsets: ``"zero"``, ``"random"`` (``step``, ``seed``), ``"random-m"`` (``step_mm``,
            ``seed``), ``"sine"`` (``amplitude`` metres, ``period`` seconds), ``"bang"``,
            ``"zigzag"``, an offsets file (CSV ``t,y`` or ``t,k``), or an array with one entry
            per sampling point after the first (floats: metres, NaN holds; integers: offset
            indices; :meth:`Plan.offsets` makes them); ``"force"``: force following on
            simulated tissue (``tissue``, ``surface``, ``force_noise`` seeded by ``seed``,
            ``force_bias``, ``servo_lag``, ``arm_stiffness``; the loop's ``force_*`` settings,
            None for the defaults of ``--force-*``), with the position-only baseline's force in
            ``summary["force"]["baseline"]``; ``"preload"``: that baseline alone.
        compensator: ``"paper"`` (Algorithm 2) or ``"ruckig"``.
        interpolation: ``"manifold"`` or ``"joint"``.
        limit_use: fraction (0, 1] of the acceleration and jerk limits the compensator, its
            fallback and the brake may use (``--limit-use``; 0.9, as ``flexpath run``).
        stop_at: request a stop along the path at this time, seconds.
        guard_strict: the strict clearance guard (``--guard-strict``) for a plan made with a
            scene or self-collision: every command keeps a certified joint brake, the stops'
            included; ``summary["guard_margin_m"]`` is the smallest margin it certified.
        scene: guard the run among this scene file instead of the plan's own
            (``--scene``), at the plan's clearance or ``clearance`` (metres); every node and
            edge of the plan is checked against it first, and a plan that was not made for
            it is refused by name.

    Raises:
        FlexpathError: bad options or offsets (named as the command-line flags), or a plan
            not made for ``scene``.
        OSError: ``scene`` cannot be read.
        KeyboardInterrupt: Ctrl-C (the simulated arm stops along the path first).
    """
    contact = None
    force = None
    if isinstance(offsets, str) and offsets in ("force", "preload"):
        contact = dict(
            tissue=tissue,
            surface=surface,
            force_noise=force_noise,
            force_bias=list(force_bias),
            servo_lag=servo_lag,
            arm_stiffness=arm_stiffness,
        )
        force = dict(
            force_target=force_target,
            force_max=force_max,
            force_contact=force_contact,
            force_sign=force_sign,
            force_bandwidth=force_bandwidth,
            force_integral=force_integral,
            force_stiffness_init=force_stiffness_init,
            force_approach=force_approach,
            force_probe=force_probe,
            force_timeout_ms=force_timeout_ms,
        )
    if isinstance(offsets, os.PathLike):
        offsets = os.fspath(offsets)
    elif not isinstance(offsets, str):
        offsets = np.asarray(offsets)
    return _core.simulate(
        plan,
        offsets,
        amplitude=amplitude,
        period=period,
        step=step,
        step_mm=step_mm,
        seed=seed,
        compensator=compensator,
        interpolation=interpolation,
        q7_filter=q7_filter,
        limit_use=limit_use,
        ramp_limit_use=ramp_limit_use,
        ramp_max_s=ramp_max_s,
        stop_at=stop_at,
        tissue=contact,
        force=force,
        guard_strict=guard_strict,
        scene=None if scene is None else os.fspath(scene),
        clearance=clearance,
    )
