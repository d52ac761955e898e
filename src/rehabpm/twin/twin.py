"""The digital twin: the MuJoCo model, its drives and the cards the controller sees.

The controller's only way in is the cards: ``twin.encoder`` (counts),
``twin.dac`` (volts in, 12-bit codes held), ``twin.dio`` (brake release,
amplifier enable, watchdog; emergency-stop input). ``twin.state()`` is the
truth, for tests, recordings and reports, never for the controller.

One physics step (``TwinOptions.physics_step_s``):

1. the amplifier turns the held DAC voltages into bridge voltages (zero
   unless the amplifier is enabled and the watchdog relay is closed);
2. the motor currents advance exactly over the step (:mod:`.drives`) and the
   drive forces ``eta G k_t i`` go to MuJoCo's actuators;
3. MuJoCo steps the multibody model (implicit-in-velocity integrator, the
   loops closed by ``connect`` constraints);
4. each brake holds or slips: an engaged brake locks its joint with a joint
   equality while the force it transmits stays below its holding force;
   above it the lock opens and the brake acts as dry friction of that force
   until the joint stops, where it locks again.

Only this module reads or writes MuJoCo data, through :class:`_Physics`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from rehabpm.description.mjcf import ModelOptions, Names, build_mjcf
from rehabpm.hardware.cards import (
    CardError,
    DigitalInputs,
    DigitalOutputs,
    IndexLatch,
    dac_code_one,
    dac_volts_one,
)
from rehabpm.kinematics import inverse_full
from rehabpm.kinematics.limbs import JointCoordinates, spherical_angles
from rehabpm.robot import Robot
from rehabpm.twin.drives import ElectricalModel, bridge_voltage_one, joint_force_per_amp

__all__ = ["Twin", "TwinOptions", "TwinState"]

N_AXES = 4
N_UPS = 3
STICK_SPEED_M_S = 1e-4
"""A slipping brake locks again once its joint is slower than this."""


@dataclass(frozen=True)
class TwinOptions:
    """Settings of the twin that are not properties of the robot.

    Attributes:
        physics_step_s: MuJoCo step; control periods must be multiples of it.
        encoder_noise_counts: standard deviation of a zero-mean count error
            added at each read (0: off). Rounded to whole counts.
        output_delay_s: transport delay between a DAC write and the amplifier
            input, a multiple of the step (0: off).
        friction_variation: relative standard deviation of each axis's
            friction, drawn at every ``reset`` (0: off).
        model: numerical settings of the generated MJCF.
    """

    physics_step_s: float = 1e-3
    encoder_noise_counts: float = 0.0
    output_delay_s: float = 0.0
    friction_variation: float = 0.0
    model: ModelOptions = field(default_factory=ModelOptions)

    def __post_init__(self) -> None:
        for name in ("physics_step_s",):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"TwinOptions.{name}: expected a positive time, got {value}")
        for name in ("encoder_noise_counts", "output_delay_s", "friction_variation"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"TwinOptions.{name}: expected a value >= 0, got {value}")
        _steps(self.output_delay_s, self.physics_step_s, "TwinOptions.output_delay_s")


def _steps(duration_s: float, step_s: float, what: str) -> int:
    """``duration_s`` in whole physics steps; raises if it is not a multiple."""
    if not math.isfinite(duration_s) or duration_s < 0.0:
        raise ValueError(f"{what}: expected a finite duration >= 0 s, got {duration_s}")
    n = round(duration_s / step_s)
    if abs(n * step_s - duration_s) > 1e-9 * max(1.0, duration_s):
        raise ValueError(f"{what}: {duration_s} s is not a multiple of the physics step {step_s} s")
    return n


@dataclass(frozen=True)
class TwinState:
    """The twin's true state (not what the controller sees).

    Attributes:
        time_s: simulated time since ``reset``.
        q: ``(4,)`` actuated joint lengths ``(q13, q23, q33, q42)``, m.
        q_dot: ``(4,)`` their rates, m/s.
        pose: ``(4,)`` platform pose ``(x, z, pitch, yaw)`` from the platform body, m, rad.
        platform_off_plane: ``(y_m, roll-like tilt rad)`` of the platform out of its
            4-DoF subspace (0 for a rigid mechanism; the closure's softness shows here).
        passive: every joint coordinate of every limb (DH tables 1 and 2).
        motor_current_a: ``(4,)`` A.
        actuator_force_n: ``(4,)`` force each drive (motor, screw friction,
            brake) exerts on its prismatic joint, N, positive extending.
        brakes_engaged: ``(4,)`` bool; ``brakes_locked`` ``(4,)``: engaged and not slipping.
        amplifier_enabled: the bridges are switching (enable written and watchdog relay closed).
        closure_error_m: largest distance between a UPS rod tip and its platform point, m.
    """

    time_s: float
    q: np.ndarray
    q_dot: np.ndarray
    pose: np.ndarray
    platform_off_plane: tuple[float, float]
    passive: JointCoordinates
    motor_current_a: np.ndarray
    actuator_force_n: np.ndarray
    brakes_engaged: np.ndarray
    brakes_locked: np.ndarray
    amplifier_enabled: bool
    closure_error_m: float


class _Physics:
    """Named accessors to the MuJoCo model and data (no raw indices elsewhere)."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.data = mujoco.MjData(model)

        def jid(name: str) -> int:
            return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

        def eid(name: str) -> int:
            return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, name)

        def sid(name: str) -> int:
            return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)

        slides = [jid(n) for n in Names.SLIDES]
        self.slide_qpos = np.array([model.jnt_qposadr[j] for j in slides])
        self.slide_dof = np.array([model.jnt_dofadr[j] for j in slides])
        self.ups_qpos = np.array(
            [[model.jnt_qposadr[jid(Names.ups_joint(i + 1, j + 1))] for j in range(3)]
             for i in range(N_UPS)]
        )  # fmt: skip
        self.rpu_qpos = np.array([model.jnt_qposadr[jid(Names.rpu_joint(j + 1))] for j in range(4)])
        self.platform = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, Names.PLATFORM)
        self.ups_rods = np.array(
            [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, Names.ups_rod(i + 1))
             for i in range(N_UPS)]
        )  # fmt: skip
        self.tip_sites = np.array([sid(Names.ups_tip_site(i + 1)) for i in range(N_UPS)])
        self.platform_sites = np.array([sid(Names.platform_site(i + 1)) for i in range(N_UPS)])
        self.brake_eq = np.array([eid(n) for n in Names.BRAKES])
        self.closure_eq = np.array([eid(n) for n in Names.CLOSURES])
        self.actuators = np.array(
            [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in Names.ACTUATORS]
        )
        # Rows of the constraint system: MuJoCo lays out equality rows first,
        # in equality-id order, three per connect and one per active joint
        # equality; the brakes come after the closures (build_mjcf's order).
        if not (
            np.all(self.closure_eq < self.brake_eq.min()) and np.all(np.diff(self.brake_eq) == 1)
        ):
            raise RuntimeError("twin model: closures must precede the brakes in the equality list")
        self.first_brake_row = 3 * N_UPS
        self.default_frictionloss = model.dof_frictionloss[self.slide_dof].copy()

    # -- actuated joints --------------------------------------------------- #
    def q(self) -> np.ndarray:
        return self.data.qpos[self.slide_qpos]

    def q_dot(self) -> np.ndarray:
        return self.data.qvel[self.slide_dof]

    def set_drive_forces(self, force_n: np.ndarray) -> None:
        self.data.ctrl[self.actuators] = force_n

    def drive_forces(self) -> np.ndarray:
        return self.data.actuator_force[self.actuators].copy()

    def set_friction(self, friction_n: np.ndarray) -> None:
        self.model.dof_frictionloss[self.slide_dof] = friction_n

    def damping_forces(self) -> np.ndarray:
        return -self.model.dof_damping[self.slide_dof] * self.q_dot()

    # -- brakes ------------------------------------------------------------ #
    def lock(self, axis: int, at_m: float) -> None:
        eq = self.brake_eq[axis]
        self.model.eq_data[eq, 0] = at_m
        self.data.eq_active[eq] = 1

    def unlock(self, axis: int) -> None:
        self.data.eq_active[self.brake_eq[axis]] = 0

    def lock_forces(self, locked: np.ndarray) -> np.ndarray:
        """Force each active brake lock applies to its joint, N (0 where unlocked).

        A joint equality's row is ``q - q_lock``; its generalised force is the
        row's force itself.
        """
        out = np.zeros(N_AXES)
        row = self.first_brake_row
        efc_force = self.data.efc_force
        for k in range(N_AXES):
            if locked[k]:
                out[k] = efc_force[row]
                row += 1
        return out

    def friction_forces(self) -> np.ndarray:
        """Dry-friction (``frictionloss``) force on each slide, N."""
        out = np.zeros(N_AXES)
        d = self.data
        rows = np.flatnonzero(d.efc_type[: d.nefc] == mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF)
        for r in rows:
            hits = np.flatnonzero(self.slide_dof == d.efc_id[r])
            if hits.size:
                out[hits[0]] = d.efc_force[r]
        return out

    # -- whole state ------------------------------------------------------- #
    def set_joints(self, joints: JointCoordinates) -> None:
        d = self.data
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        d.qacc_warmstart[:] = 0.0
        d.qpos[self.ups_qpos.ravel()] = joints.ups[:, :3].ravel()
        d.qpos[self.rpu_qpos] = joints.rpu
        d.ctrl[:] = 0.0
        d.xfrc_applied[:] = 0.0
        d.time = 0.0
        mujoco.mj_forward(self.model, d)

    def set_platform_load(self, force: np.ndarray, torque: np.ndarray) -> None:
        self.data.xfrc_applied[self.platform, :3] = force
        self.data.xfrc_applied[self.platform, 3:] = torque

    def platform_transform(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.data
        return d.xpos[self.platform].copy(), d.xmat[self.platform].reshape(3, 3).copy()

    def body_transforms(self) -> dict[str, np.ndarray]:
        """``T_f_body`` ``(4, 4)`` of every moving body, by MJCF body name."""
        m, d = self.model, self.data
        out = {}
        for body in range(1, m.nbody):
            if m.body_jntnum[body] == 0 and m.body_parentid[body] == 0:
                continue  # fixed to the world
            T = np.eye(4)
            T[:3, :3] = d.xmat[body].reshape(3, 3)
            T[:3, 3] = d.xpos[body]
            out[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, body)] = T
        return out

    def rod_rotations(self) -> np.ndarray:
        return self.data.xmat[self.ups_rods].reshape(N_UPS, 3, 3).copy()

    def ups_joint_values(self) -> np.ndarray:
        return self.data.qpos[self.ups_qpos].copy()

    def rpu_joint_values(self) -> np.ndarray:
        return self.data.qpos[self.rpu_qpos].copy()

    def closure_errors(self) -> np.ndarray:
        d = self.data
        return np.linalg.norm(
            d.site_xpos[self.tip_sites] - d.site_xpos[self.platform_sites], axis=1
        )

    def step(self) -> None:
        mujoco.mj_step(self.model, self.data)

    @property
    def time_s(self) -> float:
        return self.data.time


class _Board:
    """Every value the simulated cards and the amplifier share (one place, plain state)."""

    def __init__(self, n_delay: int) -> None:
        self.codes_list = [0] * N_AXES
        self.volts_list = [0.0] * N_AXES
        self.delay_line = [[0.0] * N_AXES for _ in range(max(n_delay, 1))]
        self.delay_head = 0
        self.n_delay = n_delay
        # Digital outputs as last written (all safe when False).
        self.brake_release = False
        self.amplifier_enable = False
        self.watchdog = False
        self.emergency_stop = False
        self.relay_ok = False
        self.last_watchdog_change_s = -math.inf
        self.count_offset = [0] * N_AXES
        self.index_seen = np.zeros(N_AXES, dtype=bool)
        self.index_counts = np.zeros(N_AXES, dtype=np.uint32)


class SimulatedEncoder:
    """PCI-1784-like: 32-bit up/down counters of each motor's encoder, with index latch."""

    def __init__(self, twin: Twin) -> None:
        self._twin = twin

    def read(self) -> np.ndarray:
        return self._twin._read_counts()

    def preset(self, counts: np.ndarray) -> None:
        self._twin._preset_counts(_channels(counts, "encoder.preset", integer=True))

    def read_index(self) -> IndexLatch:
        board = self._twin._board
        return IndexLatch(seen=board.index_seen.copy(), counts=board.index_counts.copy())

    def clear_index(self) -> None:
        self._twin._board.index_seen[:] = False
        self._twin._board.index_counts[:] = 0


class SimulatedDac:
    """PCI-1720-like: four 12-bit outputs over the configured range, held until written."""

    def __init__(self, twin: Twin) -> None:
        self._twin = twin

    def write(self, volts: np.ndarray) -> np.ndarray:
        cards = self._twin.robot.cards
        bits = cards.dac_bits
        lo, hi = cards.dac_range_v
        if len(volts) != N_AXES or np.ndim(volts) != 1:
            raise CardError(f"dac.write: expected {N_AXES} channels, got shape {np.shape(volts)}")
        codes = []
        for channel in range(N_AXES):
            v = float(volts[channel])
            if not math.isfinite(v):
                # Never output a value that was not meant: go to 0 V, then refuse.
                self._set([dac_code_one(0.0, bits, lo, hi)] * N_AXES)
                raise CardError(f"analog output: channel {channel} value {v} is not finite")
            codes.append(dac_code_one(v, bits, lo, hi))
        self._set(codes)
        return np.array(codes, dtype=np.int32)

    def _set(self, codes: list[int]) -> None:
        # Plain lists: written every control cycle; arrays are made on reading.
        cards = self._twin.robot.cards
        lo, hi = cards.dac_range_v
        board = self._twin._board
        board.codes_list = codes
        board.volts_list = [dac_volts_one(c, cards.dac_bits, lo, hi) for c in codes]

    def read_back(self) -> np.ndarray:
        stuck = self._twin.faults.dac_stuck_volts
        if stuck is not None:
            return np.full(N_AXES, stuck)
        return np.array(self._twin._board.volts_list)

    def codes(self) -> np.ndarray:
        """The codes currently held, ``(4,)`` int."""
        return np.array(self._twin._board.codes_list, dtype=np.int32)


class SimulatedDigitalIO:
    """Brake release, amplifier enable and watchdog outputs; emergency-stop input."""

    def __init__(self, twin: Twin) -> None:
        self._twin = twin

    def write(
        self,
        *,
        brake_release: bool | None = None,
        amplifier_enable: bool | None = None,
        watchdog: bool | None = None,
    ) -> None:
        board = self._twin._board
        if brake_release is not None:
            board.brake_release = bool(brake_release)
        if amplifier_enable is not None:
            board.amplifier_enable = bool(amplifier_enable)
        if watchdog is not None and bool(watchdog) != board.watchdog:
            board.watchdog = bool(watchdog)
            board.last_watchdog_change_s = self._twin._physics.data.time
            if not board.relay_ok and not board.amplifier_enable:
                # The relay closes again only on a toggling watchdog with the
                # amplifier enable off: re-enabling is a deliberate act.
                board.relay_ok = True

    def read(self) -> DigitalInputs:
        board = self._twin._board
        return DigitalInputs(emergency_stop=board.emergency_stop, watchdog_ok=board.relay_ok)

    def outputs(self) -> DigitalOutputs:
        board = self._twin._board
        return DigitalOutputs(
            brake_release=board.brake_release,
            amplifier_enable=board.amplifier_enable,
            watchdog=board.watchdog,
        )


def _channels(values: object, what: str, *, integer: bool = False) -> np.ndarray:
    arr = np.asarray(values, dtype=np.int64 if integer else float)
    if arr.shape != (N_AXES,):
        raise CardError(f"{what}: expected {N_AXES} channels, got shape {arr.shape}")
    return arr


@dataclass(frozen=True)
class _LoopConstants:
    """Per-axis constants of the step loop as tuples of plain numbers."""

    dofs: tuple[int, ...]
    qpos: tuple[int, ...]
    actuators: tuple[int, ...]
    motor_rad_per_m: tuple[float, ...]
    force_per_amp: tuple[float, ...]
    holding_n: tuple[float, ...]
    first_brake_row: int
    current_limit_a: float
    watchdog_timeout_s: float
    amplifier: object

    @classmethod
    def of(cls, robot: Robot, physics: _Physics) -> _LoopConstants:
        drives = robot.drives

        def floats(values: np.ndarray) -> tuple[float, ...]:
            return tuple(float(v) for v in values)

        return cls(
            dofs=tuple(int(v) for v in physics.slide_dof),
            qpos=tuple(int(v) for v in physics.slide_qpos),
            actuators=tuple(int(v) for v in physics.actuators),
            motor_rad_per_m=floats(drives.motor_rad_per_m),
            force_per_amp=floats(joint_force_per_amp(drives)),
            holding_n=floats(drives.brake_holding_force_n),
            first_brake_row=physics.first_brake_row,
            current_limit_a=robot.amplifier.current_limit_a,
            watchdog_timeout_s=robot.cards.watchdog_timeout_s,
            amplifier=robot.amplifier,
        )


class SimulatedCurrentSense:
    """The bridges' current-sense outputs (DRV8701 SO), as an analog input card reads them, A."""

    def __init__(self, twin: Twin) -> None:
        self._twin = twin

    def read(self) -> np.ndarray:
        return np.array(self._twin._current)


class TwinFaults:
    """Fault injection (the outside world and broken hardware, not the controller).

    Every fault stays until cleared; ``Twin.reset`` clears them all.
    """

    def __init__(self, twin: Twin) -> None:
        self._twin = twin
        self.clear()

    def clear(self) -> None:
        self.frozen_counts: list[int | None] = [None] * N_AXES
        self.encoder_dead = False
        self.runaway_volts: list[float | None] | None = None
        self.powered = True
        self.dac_stuck_volts: float | None = None

    def freeze_encoder(self, axis: int) -> None:
        """Channel ``axis`` keeps reporting its present count (a cut encoder cable)."""
        self.frozen_counts[axis] = int(self._twin._read_counts()[axis])

    def encoder_jump(self, axis: int, counts: int) -> None:
        """Channel ``axis`` jumps by ``counts`` (electrical noise on A/B)."""
        self._twin._board.count_offset[axis] += int(counts)

    def kill_encoder_card(self) -> None:
        """Every read of the counter card fails."""
        self.encoder_dead = True

    def motor_runaway(self, axis: int, volts: float) -> None:
        """While enabled, axis ``axis``'s bridge applies ``volts`` whatever the command.

        (A failed input stage of the amplifier; removing the enable still stops it.)
        """
        runaway = [None] * N_AXES if self.runaway_volts is None else list(self.runaway_volts)
        runaway[axis] = float(volts)
        self.runaway_volts = runaway

    def stick_dac(self, volts: float) -> None:
        """The analog card reads back ``volts`` on every channel (a failed output stage)."""
        self.dac_stuck_volts = float(volts)

    def power_loss(self) -> None:
        """Mains off: drives and brake coils unpowered (brakes engage), counters lost."""
        self.powered = False
        board = self._twin._board
        board.relay_ok = False

    def power_restore(self) -> None:
        """Mains back: the cards restart with counters at 0 where the robot now is."""
        self.powered = True
        twin = self._twin
        q = twin._q_list()
        twin._q0_list = list(q)
        twin._board.count_offset = [0] * N_AXES
        self.frozen_counts = [None] * N_AXES


class Twin:
    """The robot on this machine: MuJoCo multibody model, drives and simulated cards.

    Args:
        robot: the robot description (``Robot.load("robots/paper.toml")``).
        seed: seeds the optional noise and friction variation; the same seed
            and inputs give a bit-identical state trajectory.
        options: twin settings (:class:`TwinOptions`).

    After construction the twin is at the robot's home pose, as after ``reset``.
    """

    def __init__(self, robot: Robot, seed: int = 0, options: TwinOptions | None = None) -> None:
        self.robot = robot
        self.options = options or TwinOptions()
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        model_options = ModelOptions(
            **{**self.options.model.__dict__, "timestep_s": self.options.physics_step_s}
        )
        self.mjcf = build_mjcf(robot, model_options)
        self._physics = _Physics(mujoco.MjModel.from_xml_string(self.mjcf))
        drives = robot.drives
        self._motor_rad_per_m = drives.motor_rad_per_m.copy()
        self._electrical = ElectricalModel.for_step(drives.motor, self.options.physics_step_s)
        self._counter_modulus = 1 << robot.cards.counter_bits
        counts_per_m = self._motor_rad_per_m * robot.cards.counts_per_motor_rad
        self._counts_per_m_list = counts_per_m.tolist()
        self._index_angle = robot.cards.index_angle_rad.tolist()
        self._friction_n = self._physics.default_frictionloss.copy()
        # State of the step loop as plain floats and ints: per-call numpy
        # overhead on 4-element arrays exceeds the arithmetic (benchmarks/bench_twin.py).
        self._current = [0.0] * N_AXES
        self._loop = _LoopConstants.of(robot, self._physics)
        self._engaged = np.ones(N_AXES, dtype=bool)
        self._locked = np.zeros(N_AXES, dtype=bool)
        self._relock_armed = np.zeros(N_AXES, dtype=bool)
        self._any_engaged = True
        self._n_locked = 0
        self._last_duration = (math.nan, 0)
        self._board = _Board(
            _steps(self.options.output_delay_s, self.options.physics_step_s, "output_delay_s")
        )
        self.faults = TwinFaults(self)
        self.encoder = SimulatedEncoder(self)
        self.current_sense = SimulatedCurrentSense(self)
        self.dac = SimulatedDac(self)
        self.dio = SimulatedDigitalIO(self)
        self.reset(robot.geometry.home_pose)

    # -- lifecycle --------------------------------------------------------- #

    def reset(self, pose: object) -> None:
        """Put the robot at rest at ``pose`` ``(x, z, pitch, yaw)``, as after power-up.

        Brakes engaged (locked where they are), amplifiers off, DAC at 0 V,
        counters at 0, no index latched, watchdog relay open.

        Raises:
            rehabpm.kinematics.UnreachableError: the pose is outside the limits.
            rehabpm.kinematics.InvalidInputError: the pose is not 4 finite numbers.
        """
        joints = inverse_full(self.robot.geometry, pose)
        p = self._physics
        p.set_joints(joints)
        self.faults.clear()
        self._current[:] = [0.0] * N_AXES
        self._board.__init__(self._board.n_delay)
        self.dac.write(np.zeros(N_AXES))
        if self.options.friction_variation > 0.0:
            scale = 1.0 + self.options.friction_variation * self._rng.standard_normal(N_AXES)
            self._friction_n = np.maximum(p.default_frictionloss * scale, 0.0)
        else:
            self._friction_n = p.default_frictionloss.copy()
        self._engaged[:] = True
        self._any_engaged = True
        self._locked[:] = False
        self._n_locked = 0
        q = p.q().copy()
        for k in range(N_AXES):
            self._lock(k, q[k])
        self._q0_list = q.tolist()
        mujoco.mj_forward(p.model, p.data)

    def advance(self, duration_s: float) -> None:
        """Simulate ``duration_s`` (a multiple of the physics step) with the cards as they are."""
        n = self._steps_of(duration_s)
        p = self._physics
        d = p.data
        board = self._board
        c = self._loop
        electrical = self._electrical
        current = self._current
        qvel = d.qvel
        ctrl = d.ctrl
        q_before = self._q_list()
        drive_off = False
        for _ in range(n):
            if board.relay_ok and d.time - board.last_watchdog_change_s > c.watchdog_timeout_s:
                board.relay_ok = False
            enabled = board.relay_ok and board.amplifier_enable and self.faults.powered
            runaway = self.faults.runaway_volts if enabled else None
            volts = board.volts_list
            if board.n_delay:
                head = board.delay_head
                volts, board.delay_line[head] = board.delay_line[head], volts
                board.delay_head = (head + 1) % board.n_delay
            if runaway is not None:
                # A failed bridge drives its motor whatever the command (and the enable).
                for k in range(N_AXES):
                    u = (
                        runaway[k]
                        if runaway[k] is not None
                        else (bridge_voltage_one(volts[k], c.amplifier) if enabled else None)
                    )
                    if u is None:
                        current[k] = 0.0
                    else:
                        w = qvel[c.dofs[k]] * c.motor_rad_per_m[k]
                        current[k] = electrical.step_one(current[k], u, w, c.current_limit_a)
                    ctrl[c.actuators[k]] = current[k] * c.force_per_amp[k]
                drive_off = False
            elif enabled:
                for k in range(N_AXES):
                    u = bridge_voltage_one(volts[k], c.amplifier)
                    w = qvel[c.dofs[k]] * c.motor_rad_per_m[k]
                    i = electrical.step_one(current[k], u, w, c.current_limit_a)
                    current[k] = i
                    ctrl[c.actuators[k]] = i * c.force_per_amp[k]
                drive_off = False
            elif not drive_off:
                # Bridge open: no current can flow.
                for k in range(N_AXES):
                    current[k] = 0.0
                    ctrl[c.actuators[k]] = 0.0
                drive_off = True
            mujoco.mj_step(p.model, d)
            self._update_brakes(board.relay_ok and board.brake_release and self.faults.powered)
        self._latch_index(q_before, self._q_list())

    def _steps_of(self, duration_s: float) -> int:
        if duration_s != self._last_duration[0]:
            self._last_duration = (
                duration_s, _steps(duration_s, self.options.physics_step_s, "Twin.advance")
            )  # fmt: skip
        return self._last_duration[1]

    # -- brakes ------------------------------------------------------------ #

    def _lock(self, axis: int, at_m: float) -> None:
        self._physics.lock(axis, at_m)
        self._locked[axis] = True
        self._n_locked += 1
        self._friction_n_now(axis, 0.0)

    def _unlock(self, axis: int) -> None:
        self._physics.unlock(axis)
        self._locked[axis] = False
        self._n_locked -= 1

    def _friction_n_now(self, axis: int, value: float) -> None:
        self._physics.model.dof_frictionloss[self._loop.dofs[axis]] = value

    def _update_brakes(self, release: bool) -> None:
        c = self._loop
        if release:
            if self._any_engaged:
                for k in range(N_AXES):
                    if self._locked[k]:
                        self._unlock(k)
                    self._friction_n_now(k, self._friction_n[k])
                self._engaged[:] = False
                self._any_engaged = False
            return
        if not self._any_engaged:
            # Just engaged: the brakes grip; each slips until its joint stops.
            self._engaged[:] = True
            self._any_engaged = True
            self._relock_armed[:] = True
            for k in range(N_AXES):
                self._friction_n_now(k, self._friction_n[k] + c.holding_n[k])
        if self._n_locked:
            # Active brake locks are the rows after the closures, in axis order.
            efc_force = self._physics.data.efc_force
            row = c.first_brake_row
            for k in range(N_AXES):
                if not self._locked[k]:
                    continue
                force = efc_force[row]
                row += 1
                if force > c.holding_n[k] or force < -c.holding_n[k]:
                    self._unlock(k)
                    self._relock_armed[k] = False  # until the joint has moved
                    self._friction_n_now(k, self._friction_n[k] + c.holding_n[k])
        if self._n_locked < N_AXES:
            d = self._physics.data
            for k in range(N_AXES):
                if self._locked[k]:
                    continue
                v = d.qvel[c.dofs[k]]
                if v >= STICK_SPEED_M_S or v <= -STICK_SPEED_M_S:
                    self._relock_armed[k] = True
                elif self._relock_armed[k]:
                    self._lock(k, float(d.qpos[c.qpos[k]]))

    # -- counters ---------------------------------------------------------- #

    def _raw_count(self, axis: int, q_m: float) -> int:
        # The reset position is taken in the middle of a count (0), so the
        # counter reads 0 for a +/- half-count deflection around it.
        return math.floor((q_m - self._q0_list[axis]) * self._counts_per_m_list[axis] + 0.5)

    def _read_counts(self) -> np.ndarray:
        faults = self.faults
        if faults.encoder_dead:
            raise CardError("encoder card: no response (injected fault)")
        qpos = self._physics.data.qpos
        slots = self._loop.qpos
        offset = self._board.count_offset
        q0, per_m, floor = self._q0_list, self._counts_per_m_list, math.floor
        # Inline _raw_count: this runs every control cycle.
        counts = [
            floor((qpos[slots[k]] - q0[k]) * per_m[k] + 0.5) + offset[k] for k in range(N_AXES)
        ]
        for k, frozen in enumerate(faults.frozen_counts):
            if frozen is not None:
                counts[k] = frozen
        if self.options.encoder_noise_counts > 0.0:
            noise = self._rng.standard_normal(N_AXES) * self.options.encoder_noise_counts
            counts = [n + round(e) for n, e in zip(counts, noise.tolist(), strict=True)]
        # The card's wrap (hardware.cards.wrap_counts), on plain ints.
        modulus = self._counter_modulus
        return np.array([n % modulus for n in counts], dtype=np.uint32)

    def _preset_counts(self, counts: np.ndarray) -> None:
        qpos = self._physics.data.qpos
        slots = self._loop.qpos
        self._board.count_offset = [
            int(counts[k]) - self._raw_count(k, qpos[slots[k]]) for k in range(N_AXES)
        ]

    def _q_list(self) -> list[float]:
        qpos = self._physics.data.qpos
        return [qpos[i] for i in self._loop.qpos]

    def _latch_index(self, q_before: list[float], q_after: list[float]) -> None:
        """Latch the count at each index pulse crossed (once per motor turn, exact count)."""
        two_pi = 2.0 * math.pi
        for k in range(N_AXES):
            g = self._loop.motor_rad_per_m[k]
            phase = self._index_angle[k]
            before = math.floor((q_before[k] * g + phase) / two_pi)
            after = math.floor((q_after[k] * g + phase) / two_pi)
            if before == after:
                continue
            # The pulse at the turn boundary crossed last; its count is exact.
            boundary = max(before, after)
            q_index = (two_pi * boundary - phase) / g
            count = self._raw_count(k, q_index) + self._board.count_offset[k]
            self._board.index_seen[k] = True
            self._board.index_counts[k] = count % (1 << self.robot.cards.counter_bits)

    # -- fault handles (the outside world, not the controller) ------------- #

    def press_emergency_stop(self) -> None:
        """The operator presses the emergency-stop button (the input reads True)."""
        self._board.emergency_stop = True

    def release_emergency_stop(self) -> None:
        """The button is released (the input reads False)."""
        self._board.emergency_stop = False

    def set_external_load(
        self, force_f_n: object = (0.0, 0.0, 0.0), torque_f_n_m: object = (0.0, 0.0, 0.0)
    ) -> None:
        """A load on the platform at ``O_m`` in ``{f}`` (a patient's leg), held until changed.

        Raises:
            ValueError: not three finite numbers each.
        """
        force = np.asarray(force_f_n, dtype=float)
        torque = np.asarray(torque_f_n_m, dtype=float)
        if (
            force.shape != (3,)
            or torque.shape != (3,)
            or not (np.all(np.isfinite(force)) and np.all(np.isfinite(torque)))
        ):
            raise ValueError(
                f"Twin.set_external_load: expected 3 finite numbers each, got {force!r}, {torque!r}"
            )
        self._physics.set_platform_load(force, torque)

    # -- truth ------------------------------------------------------------- #

    def drive_status(self) -> tuple[list[float], bool, bool, list[float]]:
        """Cheap truth for per-cycle probes: ``(q, drives powered, all brakes engaged,
        DAC volts as commanded)`` (a stuck output reads back otherwise)."""
        board = self._board
        powered = board.relay_ok and board.amplifier_enable and self.faults.powered
        return self._q_list(), powered, bool(self._engaged.all()), list(board.volts_list)

    def actuated_truth(self, out: np.ndarray) -> None:
        """Write the true ``q`` (m), ``q_dot`` (m/s) and motor currents (A) into ``out`` ``(12,)``.

        Cheap (no MuJoCo call): for recorders that sample every cycle; ``state()``
        is the complete, slower view.
        """
        d = self._physics.data
        c = self._loop
        for k in range(N_AXES):
            out[k] = d.qpos[c.qpos[k]]
            out[4 + k] = d.qvel[c.dofs[k]]
            out[8 + k] = self._current[k]

    def body_transforms(self) -> dict[str, np.ndarray]:
        """Pose ``T_f_body`` ``(4, 4)`` of every moving body now, by name.

        Body frames are the DH frames of tables 1 and 2 (:mod:`.mjcf`):
        ``ups{i}_cross`` {1}, ``ups{i}_body`` {2}, ``ups{i}_rod`` {3};
        ``rpu_body`` {1}, ``rpu_rod`` {2}, ``rpu_cross`` {3}; ``platform`` {m}.
        """
        p = self._physics
        mujoco.mj_kinematics(p.model, p.data)
        return p.body_transforms()

    def state(self) -> TwinState:
        """The twin's true state now (copies)."""
        p = self._physics
        mujoco.mj_forward(p.model, p.data)  # positions-dependent quantities at this state
        origin, R = p.platform_transform()
        pose = np.array(
            [origin[0], origin[2], math.atan2(R[0, 2], R[2, 2]), math.atan2(R[1, 0], R[1, 1])]
        )
        ups = np.zeros((N_UPS, 6))
        ups[:, :3] = p.ups_joint_values()
        ups[:, 3:] = np.stack(spherical_angles(self.robot.geometry, p.rod_rotations(), R), axis=-1)
        passive = JointCoordinates(ups=ups, rpu=p.rpu_joint_values(), status=np.int8(0))
        force = (
            p.drive_forces()
            + p.damping_forces()
            + p.friction_forces()
            + p.lock_forces(self._locked)
        )
        return TwinState(
            time_s=float(p.time_s),
            q=p.q().copy(),
            q_dot=p.q_dot().copy(),
            pose=pose,
            platform_off_plane=(float(origin[1]), float(R[1, 2])),
            passive=passive,
            motor_current_a=np.array(self._current),
            actuator_force_n=force,
            brakes_engaged=np.full(
                N_AXES, not (self._board.relay_ok and self._board.brake_release)
            ),
            brakes_locked=self._locked.copy(),
            amplifier_enabled=bool(self._board.relay_ok and self._board.amplifier_enable),
            closure_error_m=float(np.max(p.closure_errors())),
        )
