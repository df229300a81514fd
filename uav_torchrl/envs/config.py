"""Configuration of the UAV world: geometry, threats, UAV model, sensor, reward.

Every number that defines the world lives here, with the paper's value (or our documented
choice, see docs/modelling-choices.md) as default. :class:`UAVWorldConfig` is a plain
dataclass so that Hydra can use it as a structured config and tests can build it directly.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

__all__ = ["UAVWorldConfig", "Scenario", "threats_for_density", "OBSERVATION_ENCODINGS"]

#: Choices of ``UAVWorldConfig.observation_encoding`` and the values each adds to eq. (3).
OBSERVATION_ENCODINGS = ("paper", "relative")
_EXTRA_OBSERVATIONS = {"paper": 0, "relative": 5}


@dataclass
class UAVWorldConfig:
    """Parameters of :class:`~uav_torchrl.envs.UAVWorldEnv` (units: m, s, rad unless named).

    World and threats (paper Section 4.1)
        ``x_range``/``y_range``: world rectangle (m), 300 m x 400 m by default.
        ``num_threats``: number of circular threats per world (paper: 24).
        ``threat_density``: if set, overrides ``num_threats`` with the count whose expected
        covered fraction of the world is this value (see :func:`threats_for_density`).
        ``threat_radius_range``: threat radii ~ U(low, high) (m).
        ``moving_fraction``: expected share of threats that move (each threat moves with this
        probability). ``threat_speed_range``: speeds ~ U(low, high) (m/s), heading U(-pi, pi].
    Randomised worlds (a training distribution; both off by default, the paper's world)
        ``threat_density_range``: ``(low, high)``: each world draws its density ~ U(low, high)
        and holds the count of :func:`threats_for_density` for it; the world's tensors have
        the count of ``high`` (``threat_count``), and the slots beyond a world's own count
        repeat its first threat (same disc and motion, so the world is exactly one of that
        many threats). Excludes ``threat_density``.
        ``moving_fraction_range``: ``(low, high)``: each world draws its moving share
        ~ U(low, high) in place of ``moving_fraction``.
        :meth:`UAVWorldConfig.without_randomisation` gives the fixed world they widen.
    Deployment
        ``spawn_clearance``: free margin (m) between UAV start / target and any threat edge.
        ``border_margin``: start and target keep this distance (m) from the world border.
        ``min_start_target_distance``: minimum start-target distance (m).
        ``initial_speed``: UAV speed at reset (m/s); heading U(-pi, pi], roll 0.
    UAV (paper eqs. (1), (2))
        ``v_max`` (m/s), ``phi_max`` (rad), low-pass factors ``lambda_v``, ``lambda_phi`` (per
        control step), ``roll_limit_deg``: numerical guard |phi| <= limit (< 90 deg, tan is
        singular at 90 deg), ``min_turn_speed``: speed floor (m/s) used only in g / v of the
        heading rate. ``min_speed``: floor (m/s) on the flight speed itself (a stall speed;
        0 = the paper's eq. (2), which lets the UAV slow down to a standstill). ``dt``: control
        period (s), ``substeps``: integration sub-steps per period.
        ``sigma_xdot``, ``sigma_ydot`` (m/s) and ``sigma_psidot_deg`` (deg/s): disturbances of
        eq. (1), drawn once per control period (zero-order hold); the env starts with these and
        ``UAVWorldEnv.set_disturbance`` changes them (the config is never modified).
        ``discrete_actions``: DQN mode, action in {0, 1, 2} -> a_phi in {-1, 0, 1} at the
        constant speed ``discrete_speed`` (m/s).
    Sensor (Section 2.2.1)
        ``num_rays`` rays over +-``sensor_half_angle_deg`` of the heading, range
        ``sensor_range`` (m). ``sense_border``: rays also stop at the world border.
        ``observation_history``: ``k >= 1`` frames in ``observation``: the current frame
        (eq. (3) with its encoding) followed by the ``k - 1`` before it, newest first; after a
        reset the missing frames repeat the first one (an extension beyond the paper, so a
        reactive policy can infer drift and threat motion; docs/modelling-choices.md).
    Reward (eqs. (4)-(8)) and episode
        ``reward_weights``: mu_1..mu_4. ``front_half_angle_deg``: rays within this angle of the
        heading define D_f, the distance of the threat ahead. ``reward_hit``, ``reward_crash``,
        ``reward_lost``: terminal rewards added on the final step. ``target_radius`` (m): hit
        when the UAV is this close to the target. ``max_steps``: T, truncation ("lost").
    Optional output entries
        ``output_kinematics`` (on by default): ``position`` [2] m, ``velocity`` [2] m/s,
        ``heading`` [1] rad, ``roll`` [1] rad, ``speed`` [1] m/s, ``ranges`` [R] m and
        ``target`` [2] m, copies of the world state that ``"state"`` also holds. The training
        pipeline turns them off: it reads only ``observation``, ``outcome``, ``path_length``
        and ``flight_time``, and every entry costs the collector a copy per frame.
        The others are off by default:
        ``output_threats``: ``threat_centres`` [M, 2] m, ``threat_velocities`` [M, 2] m/s and
        ``threat_radii`` [M] m. ``output_front_distance``: ``front_distance`` [1] m, D_f of
        eq. (7). ``output_reward_terms``: ``reward_terms`` [4] = r_A..r_D of eqs. (4)-(7)
        (zeros after a reset).
    Execution
        ``check_actions``: raise on NaN/inf actions. This is the only host synchronisation on
        the step path; the training pipeline turns it off. ``compile_step``: run the step and the
        reset through ``torch.compile`` where a compiler works (else eager, with a logged
        warning); the environment variable ``UAV_TORCHRL_COMPILE=0`` forces eager everywhere.
    """

    x_range: tuple[float, float] = (-150.0, 150.0)
    y_range: tuple[float, float] = (-200.0, 200.0)
    num_threats: int = 24
    threat_density: float | None = None
    threat_radius_range: tuple[float, float] = (10.0, 20.0)
    moving_fraction: float = 0.5
    threat_density_range: tuple[float, float] | None = None
    moving_fraction_range: tuple[float, float] | None = None
    threat_speed_range: tuple[float, float] = (1.0, 6.0)

    spawn_clearance: float = 10.0
    border_margin: float = 20.0
    min_start_target_distance: float = 150.0
    initial_speed: float = 20.0

    v_max: float = 45.0
    phi_max: float = math.pi / 2
    lambda_v: float = 0.2
    lambda_phi: float = 0.3
    roll_limit_deg: float = 80.0
    min_turn_speed: float = 5.0
    min_speed: float = 0.0
    g: float = 9.81
    dt: float = 0.1
    substeps: int = 4
    sigma_xdot: float = 0.0
    sigma_ydot: float = 0.0
    sigma_psidot_deg: float = 0.0
    discrete_actions: bool = False
    discrete_speed: float = 20.0

    num_rays: int = 30
    sensor_half_angle_deg: float = 45.0
    sensor_range: float = 40.0
    sense_border: bool = True

    reward_weights: tuple[float, float, float, float] = (0.3, 0.4, 0.15, 0.15)
    front_half_angle_deg: float = 15.0
    reward_hit: float = 10.0
    reward_crash: float = -10.0
    reward_lost: float = 0.0
    target_radius: float = 10.0
    max_steps: int = 1000

    output_kinematics: bool = True
    output_threats: bool = False
    output_front_distance: bool = False
    output_reward_terms: bool = False

    check_actions: bool = True
    compile_step: bool = True

    #: ``"paper"``: the 38 values of eq. (3). ``"relative"``: eq. (3) followed by
    #: (cos psi, sin psi, cos dpsi, sin dpsi, D_ut / diagonal), dpsi the signed bearing of the
    #: target relative to the heading (rad) and D_ut the distance to it (m): an extension beyond
    #: the paper (docs/modelling-choices.md).
    observation_encoding: str = "paper"
    #: Frames in ``observation`` (1: eq. (3) alone, the paper's).
    observation_history: int = 1

    def __post_init__(self) -> None:
        for name in ("x_range", "y_range", "threat_radius_range", "threat_speed_range",
                     "reward_weights"):
            value = getattr(self, name)
            try:
                setattr(self, name, tuple(float(v) for v in value))
            except (TypeError, ValueError) as err:
                raise TypeError(f"UAVWorldConfig.{name}={value!r}: expected a sequence of "
                                "numbers") from err
        for name in ("threat_density_range", "moving_fraction_range"):
            value = getattr(self, name)
            if value is None:
                continue
            try:
                setattr(self, name, tuple(float(v) for v in value))
            except (TypeError, ValueError) as err:
                raise TypeError(f"UAVWorldConfig.{name}={value!r}: expected None or two "
                                "numbers (low, high)") from err
        self._check_types()
        self.validate()

    def _check_types(self) -> None:
        """Raise ``TypeError`` naming the first scalar field whose value has the wrong type
        (the type of its default: bool, integer or number; ``threat_density`` may be None)."""
        for f in dataclasses.fields(self):
            value, default = getattr(self, f.name), f.default
            if isinstance(default, bool):
                ok, want = isinstance(value, bool), "a bool"
            elif isinstance(default, int):  # a float goes on to validate()'s ValueError
                ok = isinstance(value, (int, float)) and not isinstance(value, bool)
                want = "an integer"
            elif isinstance(default, float) or f.name == "threat_density":
                ok = (isinstance(value, (int, float)) and not isinstance(value, bool)) or (
                    default is None and value is None)
                want = "a number" if default is not None else "a number or None"
            else:
                continue
            if not ok:
                raise TypeError(f"UAVWorldConfig.{f.name}={value!r}: expected {want}, got "
                                f"{type(value).__name__}")

    # -- validation -------------------------------------------------------------------------
    def validate(self) -> None:
        """Raise ``ValueError`` naming the first invalid field and its value."""

        def bad(name: str, why: str) -> None:
            raise ValueError(f"UAVWorldConfig.{name}={getattr(self, name)!r}: {why}")

        for name in ("x_range", "y_range", "threat_radius_range", "threat_speed_range"):
            rng = getattr(self, name)
            if len(rng) != 2 or not all(math.isfinite(v) for v in rng):
                bad(name, "expected two finite numbers (low, high)")
            if rng[0] > rng[1]:
                bad(name, "low must not exceed high")
        for name in ("x_range", "y_range"):
            if getattr(self, name)[0] == getattr(self, name)[1]:
                bad(name, "the world must have a positive area")
        if self.observation_encoding not in OBSERVATION_ENCODINGS:
            bad("observation_encoding", f"expected one of {OBSERVATION_ENCODINGS}")
        if self.threat_radius_range[0] < 0:
            bad("threat_radius_range", "radii must be >= 0")
        if self.threat_speed_range[0] < 0:
            bad("threat_speed_range", "speeds must be >= 0")
        if not isinstance(self.num_threats, int) or self.num_threats < 0:
            bad("num_threats", "expected an integer >= 0")
        if self.threat_density is not None and not (0.0 < self.threat_density < 1.0):
            bad("threat_density", "a covered fraction must lie in (0, 1)")
        if not 0.0 <= self.moving_fraction <= 1.0:
            bad("moving_fraction", "expected a probability in [0, 1]")
        for name, low_ok, high_ok in (
                ("threat_density_range", lambda v: v > 0.0, lambda v: v < 1.0),
                ("moving_fraction_range", lambda v: v >= 0.0, lambda v: v <= 1.0)):
            rng = getattr(self, name)
            if rng is None:
                continue
            if len(rng) != 2 or not (low_ok(rng[0]) and high_ok(rng[1]) and rng[0] <= rng[1]):
                bad(name, "expected (low, high) with low <= high inside "
                          + ("(0, 1)" if name == "threat_density_range" else "[0, 1]"))
        if self.threat_density_range is not None and self.threat_density is not None:
            bad("threat_density_range", "set either threat_density or threat_density_range, "
                                        "not both")
        for name in ("spawn_clearance", "border_margin", "min_start_target_distance",
                     "initial_speed", "sigma_xdot", "sigma_ydot", "sigma_psidot_deg",
                     "reward_lost"):
            v = getattr(self, name)
            if not math.isfinite(v) or (name != "reward_lost" and v < 0):
                bad(name, "expected a finite number >= 0")
        for name in ("v_max", "phi_max", "dt", "g", "sensor_range", "target_radius",
                     "min_turn_speed", "discrete_speed"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                bad(name, "expected a finite number > 0")
        for name in ("lambda_v", "lambda_phi"):
            if not 0.0 < getattr(self, name) <= 1.0:
                bad(name, "a low-pass factor must lie in (0, 1]")
        if not 0.0 < self.roll_limit_deg < 90.0:
            bad("roll_limit_deg", "the roll guard must lie in (0, 90) deg: tan(90 deg) is singular")
        for name in ("substeps", "num_rays", "max_steps", "observation_history"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                bad(name, "expected an integer >= 1")
        if not 0.0 < self.sensor_half_angle_deg <= 180.0:
            bad("sensor_half_angle_deg", "expected an angle in (0, 180] deg")
        if not 0.0 <= self.front_half_angle_deg <= self.sensor_half_angle_deg:
            bad("front_half_angle_deg", "expected an angle in [0, sensor_half_angle_deg]")
        if len(self.reward_weights) != 4 or not all(math.isfinite(w) for w in self.reward_weights):
            bad("reward_weights", "expected four finite weights mu_1..mu_4")
        for name in ("reward_hit", "reward_crash"):
            if not math.isfinite(getattr(self, name)):
                bad(name, "terminal rewards must be finite")
        if self.initial_speed > self.v_max:
            bad("initial_speed", f"must not exceed v_max={self.v_max}")
        if not (math.isfinite(self.min_speed) and 0.0 <= self.min_speed <= self.v_max):
            bad("min_speed", f"expected a speed in [0, v_max={self.v_max}]")
        if self.discrete_speed > self.v_max:
            bad("discrete_speed", f"must not exceed v_max={self.v_max}")
        width = self.x_range[1] - self.x_range[0]
        height = self.y_range[1] - self.y_range[0]
        if 2 * self.border_margin >= min(width, height):
            bad("border_margin", "leaves no room to deploy the UAV and the target")
        if self.min_start_target_distance >= math.hypot(width - 2 * self.border_margin,
                                                        height - 2 * self.border_margin):
            bad("min_start_target_distance", "no two deployable points are that far apart")

    # -- derived quantities ---------------------------------------------------------------
    @property
    def world_area(self) -> float:
        """Area of the world rectangle (m^2)."""
        return (self.x_range[1] - self.x_range[0]) * (self.y_range[1] - self.y_range[0])

    @property
    def observation_size(self) -> int:
        """Length of the ``observation`` vector: ``observation_history`` frames."""
        return self.observation_history * self.frame_size

    @property
    def frame_size(self) -> int:
        """Length of one observation frame: 6 + R + 2 (eq. (3)) plus the encoding's extras."""
        return 6 + self.num_rays + 2 + _EXTRA_OBSERVATIONS[self.observation_encoding]

    @property
    def threat_count(self) -> int:
        """Threat slots per world: from ``threat_density`` (or the high end of
        ``threat_density_range``) if set, else ``num_threats``."""
        density = (self.threat_density_range[1] if self.threat_density_range is not None
                   else self.threat_density)
        if density is None:
            return self.num_threats
        return threats_for_density(density, self.world_area, self.threat_radius_range)

    @property
    def randomised(self) -> bool:
        """Whether each world draws its own density or moving share."""
        return self.threat_density_range is not None or self.moving_fraction_range is not None

    def without_randomisation(self) -> "UAVWorldConfig":
        """This config with the per-world draws off (the fixed world of ``num_threats`` /
        ``threat_density`` and ``moving_fraction``): the world a policy that learnt in the
        randomised one is evaluated in."""
        return dataclasses.replace(self, threat_density_range=None, moving_fraction_range=None)

    @property
    def roll_limit(self) -> float:
        """Roll guard (rad)."""
        return math.radians(self.roll_limit_deg)

    @classmethod
    def from_overrides(cls, base: "UAVWorldConfig | Mapping[str, Any] | None" = None,
                       **overrides: Any) -> "UAVWorldConfig":
        """Build a config from a base (config or mapping) and keyword overrides.

        Unknown keys raise ``TypeError`` listing the allowed ones.
        """
        values: dict[str, Any] = {}
        if isinstance(base, UAVWorldConfig):
            values.update(dataclasses.asdict(base))
        elif base is not None:
            values.update(dict(base))
        values.update(overrides)
        allowed = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - allowed)
        if unknown:
            raise TypeError(
                f"unknown UAVWorldConfig field(s) {unknown}; allowed: {sorted(allowed)}"
            )
        return cls(**values)


def threats_per_nat(area: float, radius_range: Sequence[float]) -> float:
    """``area / (pi E[r^2])`` for radii ``r ~ U(radius_range)``: the threat count is this times
    ``-ln(1 - density)`` (see :func:`threats_for_density`)."""
    lo, hi = float(radius_range[0]), float(radius_range[1])
    mean_r2 = (lo * lo + lo * hi + hi * hi) / 3.0  # E[r^2] for r ~ U(lo, hi)
    if mean_r2 <= 0:
        raise ValueError(f"threat_radius_range={tuple(radius_range)!r}: radii must be > 0 "
                         "to reach a density")
    return area / (math.pi * mean_r2)


def threats_for_density(density: float, area: float, radius_range: Sequence[float]) -> int:
    """Number of threats whose expected covered fraction of ``area`` is ``density``.

    Threat centres are uniform, so the covered fraction of n discs of mean area
    ``a = pi * E[r^2]`` is ``1 - exp(-n a / area)`` (Boolean model, border effects ignored).
    Solving for n gives ``n = -area * ln(1 - density) / a``, rounded to the nearest integer.
    """
    if not 0.0 < density < 1.0:
        raise ValueError(f"threat_density={density!r}: a covered fraction must lie in (0, 1)")
    return max(1, round(-math.log1p(-density) * threats_per_nat(area, radius_range)))


@dataclass
class Scenario:
    """A fixed world layout replayed at every reset (same in every batch entry).

    ``threat_centers``: (M, 2) m; ``threat_radii``: (M,) m; ``threat_velocities``: (M, 2) m/s
    (zeros for static threats; default all static); ``start``: (2,) m; ``start_heading``: rad
    (None: towards the target); ``target``: (2,) m; ``start_speed``: m/s (None: the config's
    ``initial_speed``).
    """

    threat_centers: Sequence[Sequence[float]]
    threat_radii: Sequence[float]
    start: Sequence[float]
    target: Sequence[float]
    threat_velocities: Sequence[Sequence[float]] | None = None
    start_heading: float | None = None
    start_speed: float | None = None

    def validate(self, config: UAVWorldConfig) -> None:
        """Raise ``ValueError`` if the scenario is inconsistent or the start/target is unsafe."""
        m = len(self.threat_radii)
        if len(self.threat_centers) != m or any(len(c) != 2 for c in self.threat_centers):
            raise ValueError(f"Scenario.threat_centers must have shape ({m}, 2), got "
                             f"{[list(c) for c in self.threat_centers]!r}")
        if self.threat_velocities is not None and (
            len(self.threat_velocities) != m or any(len(v) != 2 for v in self.threat_velocities)
        ):
            raise ValueError(f"Scenario.threat_velocities must have shape ({m}, 2)")
        for i, r in enumerate(self.threat_radii):
            if not (math.isfinite(r) and r >= 0):
                raise ValueError(f"Scenario.threat_radii[{i}]={r!r}: radii must be finite and >= 0")
        for name in ("threat_centers", "threat_velocities"):
            for i, v in enumerate(getattr(self, name) or ()):
                if not all(math.isfinite(x) and abs(x) < 1e30 for x in v):
                    raise ValueError(f"Scenario.{name}[{i}]={list(v)!r}: expected two finite "
                                     "numbers of float32 range")
        for name in ("start", "target"):
            p = getattr(self, name)
            if len(p) != 2 or not all(math.isfinite(v) for v in p):
                raise ValueError(f"Scenario.{name}={p!r}: expected two finite coordinates")
            if not (config.x_range[0] < p[0] < config.x_range[1]
                    and config.y_range[0] < p[1] < config.y_range[1]):
                raise ValueError(f"Scenario.{name}={tuple(p)!r} lies outside the world "
                                 f"x in {config.x_range}, y in {config.y_range}")
            for i, (c, r) in enumerate(zip(self.threat_centers, self.threat_radii)):
                if math.dist(p, c) <= r:
                    raise ValueError(f"Scenario.{name}={tuple(p)!r} lies inside or on threat {i} "
                                     f"(centre {tuple(c)!r}, radius {r!r})")
        if self.start_heading is not None and not math.isfinite(self.start_heading):
            raise ValueError(f"Scenario.start_heading={self.start_heading!r}: expected a finite "
                             "angle (rad)")
        if self.start_speed is not None and not 0 <= self.start_speed <= config.v_max:
            raise ValueError(f"Scenario.start_speed={self.start_speed!r}: expected [0, v_max]")
