"""Kinematics benchmark: latency of single calls and throughput of batches, on one core.

What is measured (all inputs come from the UPV lab's real TRR8 trajectory,
``shared/data/upv-lab``: 8793 Cartesian rows ``x z pitch yaw`` and joint rows
``q13 q23 q33 q42``; with ``--robot paper`` the Cartesian path shrunk to
stay clear of that geometry's singularities, see ``load_trajectory``):

1. ``inverse`` on one pose ``(4,)``: every call timed on its own
   (``perf_counter_ns`` around the call), so p99 and worst are real per-call
   latencies. Target: median <= 5 µs.
2. ``forward`` one sample at a time, warm-started as in a control loop: walk
   the joint rows in order, guess = the pose solved at the previous sample.
   Target: median <= 20 µs. Also reports the mean Newton iterations and the
   number of non-converged samples (must be 0).
3. batch ``inverse`` on >= 1e6 poses (the Cartesian rows tiled). Target:
   >= 1e7 poses/s.
4. batch ``forward`` on >= 2e5 joint rows with guess = Cartesian row + 1e-4
   (m or rad, every coordinate): a measured trajectory with the reference as
   guess. Target: >= 1e6 poses/s. Batch ``forward`` without a guess
   (continuation from home) is reported too, without a target.
5. the 4-equation ``forward`` against the paper's 11-equation
   ``forward_full`` on the same samples and guesses, (a) as numpy batches,
   (b) as single warm-started calls. Target: 4-eq >= 10x faster (ratio of
   medians measured in the same run).

How it is measured: the process (all its threads) is pinned to one CPU with
``os.sched_setaffinity`` where the OS offers it; times come from
``time.perf_counter_ns``; single calls run after a warm-up, batches after one
untimed run. The garbage collector stays enabled, as in a real loop.

How to read it: latency rows give median, p99 and worst (max) per call in µs;
batch rows give poses/s of the median run and of the slowest run ("worst");
ratio rows give the ratio of the same statistic of the two solvers (median
to median, worst to worst). ``met`` judges the median against the target; the
worst case is shown because a real-time loop lives by it (Ruckig). On a
shared virtual machine the worst case includes preemption by the hypervisor
and other processes; compare medians across machines, worst cases only on an
idle, isolated core.

Every answer is checked: poses must agree with the forward solve of the lab
row (batch, tolerance 1e-12 m) to within 1e-8, joint values with an
independent closed form to within 1e-8 m, and every solve must converge.
A missed target only reports (exit 0); a wrong answer exits 1; missing data 2.

Run: ``python benchmarks/bench_kinematics.py --out out/bench/kinematics.json``
(``make bench``); ``--quick`` is a smoke run of a few seconds.
"""

from __future__ import annotations

import argparse
import datetime as dt
import gc
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from rehabpm import kinematics as k
from rehabpm.geometry import Geometry

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "data" / "upv-lab"
CART_FILE = "ref_cart_TRR8_CF1_V1.txt"
JOINT_FILE = "ref_qinde_TRR8_CF1_V1.txt"
DEFAULT_OUT = Path("out/bench/kinematics.json")

ANSWER_TOLERANCE = 1e-8
"""Largest accepted pose (m, rad) or joint (m) difference from the reference."""
REFERENCE_TOLERANCE_M = 1e-12
"""Tolerance of the batch forward solve that defines the reference poses."""
GUESS_OFFSET = 1e-4
"""Offset added to every coordinate of the Cartesian rows to make a batch guess, m or rad."""
PAPER_PATH_SCALE = 0.3
"""Shrink factor of the lab path for the paper's geometry (it keeps ``cond J`` below ~300)."""
LAB_ROUNDING_SANITY = 1e-3
"""The reference must stay this close to the lab's Cartesian rows (they are rounded to 1e-6)."""

TARGET_INVERSE_ONE_US = 5.0
TARGET_FORWARD_ONE_US = 20.0
TARGET_INVERSE_BATCH_PER_S = 1e7
TARGET_FORWARD_BATCH_PER_S = 1e6
TARGET_SPEEDUP = 10.0


@dataclass(frozen=True)
class Sizes:
    """How much work each case does."""

    inverse_calls: int
    warmup_calls: int
    forward_passes: int
    forward_rows: int | None  # None: the whole trajectory
    inverse_batch: int
    forward_batch: int
    forward_no_guess: int | None  # None: the whole trajectory
    compare_batch: int
    compare_calls: int
    repeats: int
    compare_repeats: int


FULL = Sizes(
    inverse_calls=20_000,
    warmup_calls=2_000,
    forward_passes=5,
    forward_rows=None,
    inverse_batch=1_000_000,
    forward_batch=200_000,
    forward_no_guess=None,
    compare_batch=20_000,
    compare_calls=2_000,
    repeats=7,
    compare_repeats=5,
)
QUICK = Sizes(
    inverse_calls=2_000,
    warmup_calls=200,
    forward_passes=1,
    forward_rows=2_000,
    inverse_batch=100_000,
    forward_batch=20_000,
    forward_no_guess=1_000,
    compare_batch=2_000,
    compare_calls=100,
    repeats=3,
    compare_repeats=2,
)


@dataclass
class Case:
    """One row of the report. ``unit`` says how to read median/p99/worst."""

    id: str
    title: str
    unit: str  # "us" (per call, lower is better), "poses/s" or "x" (higher is better)
    median: float
    p99: float | None
    worst: float
    target: float | None = None
    met: bool | None = None
    details: dict = field(default_factory=dict)

    def judge(self, target: float | None) -> Case:
        self.target = target
        if target is not None:
            self.met = self.median <= target if self.unit == "us" else self.median >= target
        return self


class Checks:
    """Collects answer checks; any failure makes the run exit 1."""

    def __init__(self) -> None:
        self.failures: list[str] = []
        self.items: list[dict] = []

    def near(self, what: str, got: np.ndarray, want: np.ndarray) -> float:
        err = float(np.max(np.abs(got - want))) if got.size else 0.0
        ok = bool(err <= ANSWER_TOLERANCE)  # NaN fails
        self.items.append({"check": what, "max_abs_error": err, "ok": ok})
        if not ok:
            self.failures.append(f"{what}: max abs error {err:.3g} > {ANSWER_TOLERANCE:g}")
        return err

    def zero(self, what: str, count: int) -> int:
        self.items.append({"check": what, "count": count, "ok": count == 0})
        if count:
            self.failures.append(f"{what}: {count} (must be 0)")
        return count


# --------------------------------------------------------------------------- #
# Machine and pinning
# --------------------------------------------------------------------------- #


def pin_to_one_cpu(cpu: int | None) -> dict:
    """Pin this process and every thread it already runs (e.g. OpenBLAS's) to one CPU."""
    if not hasattr(os, "sched_setaffinity"):
        return {"pinned": False, "reason": "os.sched_setaffinity is not available"}
    allowed = sorted(os.sched_getaffinity(0))
    chosen = allowed[-1] if cpu is None else cpu
    if chosen not in allowed:
        raise SystemExit(f"--cpu {chosen}: not among the CPUs this process may use {allowed}")
    task_dir = Path("/proc/self/task")
    tids = [int(p.name) for p in task_dir.iterdir()] if task_dir.is_dir() else [0]
    for tid in tids:
        try:
            os.sched_setaffinity(tid, {chosen})
        except OSError:
            pass  # a thread that ended meanwhile
    return {"pinned": True, "cpu": chosen, "allowed_before": allowed, "threads_pinned": len(tids)}


def _lscpu() -> dict[str, str]:
    try:
        text = subprocess.run(
            ["lscpu"], capture_output=True, text=True, check=True, timeout=10
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return {}
    out = {}
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep:
            out[key.strip()] = value.strip()
    return out


def _git_revision() -> str | None:
    try:
        return subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
            cwd=REPO,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None


def _blas() -> str | None:
    try:
        blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
    except Exception:  # the config layout differs across numpy versions
        return None
    return f"{blas.get('name')} {blas.get('version')}"


def machine_info() -> dict:
    cpu = _lscpu()
    keys = (
        "Model name",
        "CPU(s)",
        "Thread(s) per core",
        "Core(s) per socket",
        "Socket(s)",
        "Hypervisor vendor",
        "Virtualization type",
        "CPU max MHz",
        "L1d cache",
        "L2 cache",
        "L3 cache",
    )
    env_prefixes = ("OPENBLAS", "OMP_", "MKL_", "GOTO")
    return {
        "cpu_model": cpu.get("Model name") or platform.processor() or None,
        "platform_processor": platform.processor(),
        "lscpu": {key: cpu[key] for key in keys if key in cpu},
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": f"{platform.python_implementation()} {platform.python_version()}",
        "numpy": np.__version__,
        "blas": _blas(),
        "env": {name: v for name, v in os.environ.items() if name.startswith(env_prefixes)},
        "git": _git_revision(),
    }


# --------------------------------------------------------------------------- #
# Data
# --------------------------------------------------------------------------- #


@dataclass(frozen=True)
class Trajectory:
    cart: np.ndarray  # (n, 4) Cartesian rows (x, z, pitch, yaw), m and rad
    q: np.ndarray  # (n, 4) joint rows (q13, q23, q33, q42), m
    pose: np.ndarray  # (n, 4) reference: the forward solve of q, tolerance 1e-12 m
    q_source: str


def closed_form_q(g: Geometry, pose: np.ndarray) -> np.ndarray:
    """Leg lengths written out from rotation matrices: an independent inverse for the checks."""
    R = k.rotation_f_m(pose[..., 2], pose[..., 3])
    p_f_m = np.stack([pose[..., 0], np.zeros(pose.shape[:-1]), pose[..., 1]], axis=-1)
    legs = p_f_m[..., None, :] + np.einsum("...ij,kj->...ki", R, g.p_m_a) - g.p_f_A0
    q = np.empty(pose.shape)
    q[..., :3] = np.linalg.norm(legs, axis=-1)
    q[..., 3] = np.hypot(pose[..., 0] - g.x4_m, pose[..., 1])
    return q


def load_trajectory(g: Geometry, robot: str, data: Path, checks: Checks) -> Trajectory:
    """The lab trajectory for ``robot`` and its reference poses (see :class:`Trajectory`).

    For ``upv_lab_config1`` these are the lab's own rows. The joint rows do not
    fit another geometry, and the full Cartesian path crosses a Type II
    singularity of the paper's geometry (``det J`` changes sign), so for
    ``paper`` the path is shrunk by :data:`PAPER_PATH_SCALE` about its mean
    position with the platform level, and ``q`` is its inverse kinematics.
    """
    cart_path, joint_path = data / CART_FILE, data / JOINT_FILE
    if not (cart_path.is_file() and joint_path.is_file()):
        raise FileNotFoundError(f"lab trajectory not found: {cart_path}, {joint_path}")
    cart = np.loadtxt(cart_path)
    if robot == "upv_lab_config1":
        q, source = np.loadtxt(joint_path), JOINT_FILE
    else:
        centre = np.array([cart[:, 0].mean(), cart[:, 1].mean(), 0.0, 0.0])
        cart = centre + PAPER_PATH_SCALE * (cart - centre)
        inv = k.inverse(g, cart)
        checks.zero(f"{robot}: shrunk lab poses out of reach", int(np.count_nonzero(~inv.ok)))
        q = inv.q
        source = f"inverse({robot}, {CART_FILE} shrunk by {PAPER_PATH_SCALE} about its mean)"
    ref = k.forward(g, q, guess=cart, tol=REFERENCE_TOLERANCE_M)
    checks.zero("reference forward solve: non-converged", int(np.count_nonzero(~ref.converged)))
    drift = float(np.max(np.abs(ref.pose - cart)))
    if not drift <= LAB_ROUNDING_SANITY:
        checks.failures.append(
            f"reference poses are {drift:.3g} from the lab's Cartesian rows: wrong assembly mode?"
        )
    # Every sample must be in the home working mode, else "the" answer is ambiguous.
    home_sign = np.sign(np.linalg.det(k.jacobian(g, g.home_pose)))
    det = np.linalg.det(k.jacobian(g, ref.pose))
    checks.zero("reference poses outside the home working mode", int(np.sum(det * home_sign <= 0)))
    return Trajectory(cart=cart, q=q, pose=ref.pose, q_source=source)


def tile_rows(rows: np.ndarray, n: int) -> np.ndarray:
    return np.ascontiguousarray(np.resize(rows, (n, rows.shape[1])))


# --------------------------------------------------------------------------- #
# Timing helpers
# --------------------------------------------------------------------------- #


def latency_stats(ns: list[int]) -> dict:
    us = np.asarray(ns, dtype=float) / 1e3
    return {
        "calls": int(us.size),
        "mean_us": float(us.mean()),
        "min_us": float(us.min()),
        "p50_us": float(np.median(us)),
        "p90_us": float(np.percentile(us, 90)),
        "p99_us": float(np.percentile(us, 99)),
        "p99_9_us": float(np.percentile(us, 99.9)),
        "max_us": float(us.max()),
    }


def latency_case(case_id: str, title: str, stats: dict, **details: object) -> Case:
    return Case(
        case_id,
        title,
        "us",
        stats["p50_us"],
        stats["p99_us"],
        stats["max_us"],
        details={"latency": stats, **details},
    )


def time_batch(run: Callable[[], object], repeats: int) -> tuple[list[float], object]:
    """Wall times (s) of ``repeats`` runs after one untimed run, and the last result."""
    result = run()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        result = run()
        times.append((time.perf_counter_ns() - t0) / 1e9)
    return times, result


def throughput_case(case_id: str, title: str, n: int, times: list[float], **details) -> Case:
    return Case(
        case_id,
        title,
        "poses/s",
        n / float(np.median(times)),
        None,
        n / max(times),
        details={"samples": n, "repeat_times_s": times, **details},
    )


def timer_overhead_ns(n: int = 20_000) -> float:
    clock = time.perf_counter_ns
    laps = []
    for _ in range(n):
        t0 = clock()
        laps.append(clock() - t0)
    return float(np.median(laps))


# --------------------------------------------------------------------------- #
# The cases
# --------------------------------------------------------------------------- #


def bench_inverse_one(g: Geometry, traj: Trajectory, sizes: Sizes, checks: Checks) -> Case:
    row = traj.cart.shape[0] // 2
    pose = traj.cart[row].copy()
    inverse, clock = k.inverse, time.perf_counter_ns
    for _ in range(sizes.warmup_calls):
        inverse(g, pose)
    ns = [0] * sizes.inverse_calls
    results = [None] * sizes.inverse_calls
    for i in range(sizes.inverse_calls):
        t0 = clock()
        out = inverse(g, pose)
        ns[i] = clock() - t0
        results[i] = out
    err = checks.near(
        "1 inverse(one pose) vs closed form", np.array(results), closed_form_q(g, pose)
    )
    return latency_case(
        "inverse_one",
        "inverse, one pose",
        latency_stats(ns),
        pose_row=row,
        pose=pose.tolist(),
        max_abs_error_m=err,
    ).judge(TARGET_INVERSE_ONE_US)


def bench_forward_one(g: Geometry, traj: Trajectory, sizes: Sizes, checks: Checks) -> Case:
    n = traj.q.shape[0] if sizes.forward_rows is None else sizes.forward_rows
    rows = list(traj.q[:n])
    forward, clock = k.forward, time.perf_counter_ns
    prev = traj.cart[0].copy()
    for q in rows[: sizes.warmup_calls]:
        prev = forward(g, q, guess=prev).pose
    ns: list[int] = []
    poses, converged, iterations = [], [], []
    for _ in range(sizes.forward_passes):
        prev = traj.cart[0].copy()  # a controller starts from the known initial pose
        for q in rows:
            t0 = clock()
            r = forward(g, q, guess=prev)
            ns.append(clock() - t0)
            prev = r.pose
            poses.append(prev)
            converged.append(r.converged)
            iterations.append(r.iterations)
    not_converged = checks.zero("2 forward(one, warm) non-converged", converged.count(False))
    want = np.tile(traj.pose[:n], (sizes.forward_passes, 1))
    err = checks.near("2 forward(one, warm) vs reference", np.array(poses), want)
    return latency_case(
        "forward_one_warm",
        "forward, one sample, warm-started",
        latency_stats(ns),
        samples_per_pass=n,
        passes=sizes.forward_passes,
        mean_iterations=float(np.mean(iterations)),
        max_iterations=int(np.max(iterations)),
        not_converged=not_converged,
        max_abs_error=err,
    ).judge(TARGET_FORWARD_ONE_US)


def bench_inverse_batch(g: Geometry, traj: Trajectory, sizes: Sizes, checks: Checks) -> Case:
    n_rows = traj.cart.shape[0]
    reps = math.ceil(sizes.inverse_batch / n_rows)
    poses = tile_rows(traj.cart, reps * n_rows)
    times, result = time_batch(lambda: k.inverse(g, poses), sizes.repeats)
    checks.zero("3 inverse(batch) status not OK", int(np.count_nonzero(~result.ok)))
    want = closed_form_q(g, traj.cart)
    err = checks.near("3 inverse(batch) vs closed form", result.q.reshape(reps, n_rows, 4), want)
    return throughput_case(
        "inverse_batch",
        f"inverse, batch of {poses.shape[0]:,}",
        poses.shape[0],
        times,
        max_abs_error_m=err,
    ).judge(TARGET_INVERSE_BATCH_PER_S)


def bench_forward_batch(
    g: Geometry, traj: Trajectory, sizes: Sizes, checks: Checks
) -> tuple[Case, Case]:
    n = sizes.forward_batch
    q = tile_rows(traj.q, n)
    guess = tile_rows(traj.cart + GUESS_OFFSET, n)
    want = tile_rows(traj.pose, n)
    times, r = time_batch(lambda: k.forward(g, q, guess=guess), sizes.repeats)
    checks.zero("4 forward(batch, guess) non-converged", int(np.count_nonzero(~r.converged)))
    err = checks.near("4 forward(batch, guess) vs reference", r.pose, want)
    guessed = throughput_case(
        "forward_batch_guess",
        f"forward, batch of {n:,}, guess = lab row + {GUESS_OFFSET:g}",
        n,
        times,
        mean_iterations=float(np.mean(r.iterations)),
        max_iterations=int(np.max(r.iterations)),
        max_abs_error=err,
    ).judge(TARGET_FORWARD_BATCH_PER_S)

    m = traj.q.shape[0] if sizes.forward_no_guess is None else sizes.forward_no_guess
    q_m = np.ascontiguousarray(traj.q[:m])
    times, r = time_batch(lambda: k.forward(g, q_m), max(2, sizes.repeats - 2))
    checks.zero("4 forward(batch, no guess) not OK", int(np.count_nonzero(~r.converged)))
    err = checks.near("4 forward(batch, no guess) vs reference", r.pose, traj.pose[:m])
    unguessed = throughput_case(
        "forward_batch_no_guess",
        f"forward, batch of {m:,}, no guess (from home)",
        m,
        times,
        mean_iterations=float(np.mean(r.iterations)),
        max_abs_error=err,
    ).judge(None)
    return guessed, unguessed


def bench_four_vs_eleven(g: Geometry, traj: Trajectory, sizes: Sizes, checks: Checks) -> list[Case]:
    n = sizes.compare_batch
    q = tile_rows(traj.q, n)
    guess = tile_rows(traj.cart + GUESS_OFFSET, n)
    want = tile_rows(traj.pose, n)
    reps = sizes.compare_repeats
    t4, r4 = time_batch(lambda: k.forward(g, q, guess=guess), reps)
    t11, r11 = time_batch(lambda: k.forward_full(g, q, guess=guess), reps)
    for name, r in (("forward", r4), ("forward_full", r11)):
        checks.zero(f"5a {name}(batch) non-converged", int(np.count_nonzero(~r.converged)))
        checks.near(f"5a {name}(batch) vs reference", r.pose, want)
    diff_batch = float(np.max(np.abs(r4.pose - r11.pose)))
    batch = Case(
        "speedup_batch",
        f"4-eq vs 11-eq, batch of {n:,}",
        "x",
        float(np.median(t11) / np.median(t4)),
        None,
        max(t11) / max(t4),
        details={
            "samples": n,
            "forward_times_s": t4,
            "forward_full_times_s": t11,
            "forward_poses_per_s": n / float(np.median(t4)),
            "forward_full_poses_per_s": n / float(np.median(t11)),
            "forward_mean_iterations": float(np.mean(r4.iterations)),
            "forward_full_mean_iterations": float(np.mean(r11.iterations)),
            "max_abs_pose_difference": diff_batch,
        },
    ).judge(TARGET_SPEEDUP)

    m = sizes.compare_calls
    q_rows, g_rows = list(q[:m]), list(guess[:m])
    clock = time.perf_counter_ns
    stats, poses = {}, {}
    for name, solve in (("forward", k.forward), ("forward_full", k.forward_full)):
        for i in range(min(m, sizes.warmup_calls)):
            solve(g, q_rows[i], guess=g_rows[i])
        ns, out, bad = [0] * m, [None] * m, 0
        for i in range(m):
            t0 = clock()
            r = solve(g, q_rows[i], guess=g_rows[i])
            ns[i] = clock() - t0
            out[i] = r.pose
            bad += not r.converged
        checks.zero(f"5b {name}(one) non-converged", bad)
        poses[name] = np.array(out)
        checks.near(f"5b {name}(one) vs reference", poses[name], want[:m])
        stats[name] = latency_stats(ns)
    s4, s11 = stats["forward"], stats["forward_full"]
    diff_one = float(np.max(np.abs(poses["forward"] - poses["forward_full"])))
    single = Case(
        "speedup_one",
        f"4-eq vs 11-eq, {m:,} single calls",
        "x",
        s11["p50_us"] / s4["p50_us"],
        s11["p99_us"] / s4["p99_us"],
        s11["max_us"] / s4["max_us"],
        details={
            "calls": m,
            "forward_latency": s4,
            "forward_full_latency": s11,
            "max_abs_pose_difference": diff_one,
        },
    ).judge(TARGET_SPEEDUP)
    return [batch, single]


# --------------------------------------------------------------------------- #
# Report
# --------------------------------------------------------------------------- #


def _fmt(value: float | None, unit: str) -> str:
    if value is None:
        return "-"
    if unit == "us":
        return f"{value:.3g} µs" if value < 1e3 else f"{value:,.0f} µs"
    if unit == "poses/s":
        return f"{value / 1e6:.3g} M/s"
    return f"{value:.3g}x"


def _fmt_target(case: Case) -> str:
    if case.target is None:
        return "(info)"
    op = "<=" if case.unit == "us" else ">="
    return f"{op} {_fmt(case.target, case.unit)}"


def report(console: Console, cases: list[Case], title: str) -> None:
    table = Table(title=title)
    for name in ("case", "median", "p99", "worst", "target", "met"):
        table.add_column(name, justify="left" if name == "case" else "right", no_wrap=True)
    for c in cases:
        met = "-" if c.met is None else ("[green]yes[/]" if c.met else "[red]no[/]")
        table.add_row(
            c.title,
            _fmt(c.median, c.unit),
            _fmt(c.p99, c.unit),
            _fmt(c.worst, c.unit),
            _fmt_target(c),
            met,
        )
    console.print(table)


def run(*, robot: str, data: Path, out: Path, quick: bool, cpu: int | None) -> int:
    console = Console()
    if not console.is_terminal:  # a log file: do not wrap the table at 80 columns
        console = Console(width=120)
    pinning = pin_to_one_cpu(cpu)
    started = dt.datetime.now(dt.UTC)
    load_before = os.getloadavg() if hasattr(os, "getloadavg") else None
    sizes = QUICK if quick else FULL
    checks = Checks()
    g = Geometry.paper() if robot == "paper" else Geometry.upv_lab_config1()
    try:
        traj = load_trajectory(g, robot, data, checks)
    except FileNotFoundError as exc:
        console.print(f"[red]{exc}[/] (pass --data DIR)")
        return 2
    overhead = timer_overhead_ns()
    wall0 = time.perf_counter()
    cases: list[Case] = []
    for bench in (bench_inverse_one, bench_forward_one, bench_inverse_batch):
        gc.collect()
        cases.append(bench(g, traj, sizes, checks))
    gc.collect()
    cases.extend(bench_forward_batch(g, traj, sizes, checks))
    gc.collect()
    cases.extend(bench_four_vs_eleven(g, traj, sizes, checks))
    wall = time.perf_counter() - wall0

    machine = machine_info()
    title = (
        f"rehabpm kinematics, {robot}{' (quick)' if quick else ''}: "
        f"{machine['cpu_model']}, CPU {pinning.get('cpu', '?')}, "
        f"{started:%Y-%m-%d %H:%M} UTC"
    )
    report(console, cases, title)
    console.print("M/s = million poses per second; worst = slowest call or slowest run")
    fwd_one = next(c for c in cases if c.id == "forward_one_warm").details
    console.print(
        f"forward one sample: non-converged = {fwd_one['not_converged']}, "
        f"mean iterations = {fwd_one['mean_iterations']:.3f} "
        f"(max {fwd_one['max_iterations']})"
    )
    for c in cases:
        if c.id.startswith("speedup"):
            console.print(
                f"{c.title}: max |forward - forward_full| = "
                f"{c.details['max_abs_pose_difference']:.2e}"
            )
    met = [c.met for c in cases if c.met is not None]
    console.print(
        f"targets met: {sum(met)} of {len(met)}; timer overhead {overhead:.0f} ns/call "
        f"(not subtracted); {wall:.1f} s"
    )

    document = {
        "schema": 1,
        "benchmark": "rehabpm kinematics",
        "date_utc": started.isoformat(timespec="seconds"),
        "quick": quick,
        "robot": robot,
        "data": {
            "directory": str(data),
            "cartesian": CART_FILE,
            "joints": traj.q_source,
            "rows": int(traj.cart.shape[0]),
            "reference": f"forward(q rows, guess = Cartesian rows, tol = {REFERENCE_TOLERANCE_M})",
            "reference_vs_lab_cartesian_max_abs": float(np.max(np.abs(traj.pose - traj.cart))),
        },
        "machine": machine,
        "settings": {
            "pinning": pinning,
            "timer": "time.perf_counter_ns",
            "timer_overhead_ns": overhead,
            "gc_enabled": gc.isenabled(),
            "sizes": asdict(sizes),
            "answer_tolerance": ANSWER_TOLERANCE,
            "guess_offset": GUESS_OFFSET,
            "load_average_before": load_before,
            "load_average_after": os.getloadavg() if hasattr(os, "getloadavg") else None,
            "wall_time_s": wall,
        },
        "cases": [asdict(c) for c in cases],
        "targets": {"met": sum(met), "total": len(met)},
        "checks": {"ok": not checks.failures, "failures": checks.failures, "items": checks.items},
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    console.print(f"wrote {out}")
    if checks.failures:
        console.print("[red]wrong answers:[/]")
        for failure in checks.failures:
            console.print(f"  {failure}")
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON report path")
    parser.add_argument("--quick", action="store_true", help="short smoke run (a few seconds)")
    parser.add_argument("--robot", choices=("paper", "upv_lab_config1"), default="upv_lab_config1")
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="UPV lab trajectory folder")
    parser.add_argument("--cpu", type=int, default=None, help="CPU to pin to (default: last one)")
    args = parser.parse_args(argv)
    return run(robot=args.robot, data=args.data, out=args.out, quick=args.quick, cpu=args.cpu)


if __name__ == "__main__":
    sys.exit(main())
