"""The quadplane's physics in-process: a thin, fast wrapper around one
JSBSim ``FGFDMExec`` running ``sil/aircraft/quadplane``.

``FlightModel`` steps JSBSim at a fixed physics rate (default 400 Hz),
applies the 8 actuator channels of :mod:`kernel.channels`, starts from one of
three initial conditions (on the ground, hovering, trimmed cruise) in
steady wind with optional seeded Dryden turbulence (:mod:`sil.turbulence`,
written every physics step to JSBSim's ``atmosphere/gust-*-fps``, which it
adds to the steady wind; JSBSim's own turbulence model stays off), for an
:class:`sil.airframe.Airframe` (nominal by default), and returns the truth
state as :class:`kernel.state.VehicleState` (SI units, NED, body axes).

Every initial condition starts in equilibrium: the trim is solved on the
model itself (:mod:`sil.trim`) and the actuator and rotor lags start at the
trimmed values, so a run with ``trim_controls`` held shows no transient.

Nothing is written to the working directory (JSBSim output is disabled);
JSBSim's console banner is silenced.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from kernel import channels
from kernel.errors import ConfigError
from kernel.state import (
    HOME,
    HOME_ELEVATION_M,
    HOME_LAT_DEG,
    HOME_LON_DEG,
    InitialCondition,
    VehicleState,
    Wind,
    check_seed,
    euler_to_quaternion,
)
from sil import trim
from sil.airframe import Airframe
from sil.errors import ModelError, PhysicsDiverged
from sil.seeds import rng_for
from sil.turbulence import DrydenTurbulence

FT = 0.3048  # m per ft
LBF = 4.4482216152605  # N per lbf
SLUG = 14.59390294  # kg per slug
PSF = 47.880258889  # Pa per lbf/ft^2

DEFAULT_AIRCRAFT_DIR = Path(__file__).resolve().parent / "aircraft" / "quadplane"

_GUST_PROPS = tuple(f"atmosphere/gust-{a}-fps" for a in ("north", "east", "down"))

# Divergence limits: no flyable state of a 5 kg airframe goes past these.
MAX_BODY_RATE_RADPS = 50.0
MAX_SPEED_MPS = 100.0

# A fixed reset file loaded before every IC (see _place); any aircraft.
_CANONICAL_IC = DEFAULT_AIRCRAFT_DIR / "canonical_ic.xml"
_CHANNEL_PROPS = tuple(f"fcs/channel/{name}" for name in channels.NAMES)
# Every run starts at the bundled home (see _place): positions are offsets from it.
_HOME_NED = HOME.ned


def _air_body(airspeed: float, alpha: float, beta: float) -> np.ndarray:
    """Velocity relative to the air in body axes (m/s) at ``airspeed`` true
    airspeed, angle of attack ``alpha`` and sideslip ``beta`` (rad)."""
    return airspeed * np.array([
        math.cos(alpha) * math.cos(beta), math.sin(beta), math.sin(alpha) * math.cos(beta)])


def _body_to_ned(phi: float, theta: float, psi: float) -> np.ndarray:
    """Rotation matrix body -> NED for ZYX Euler angles (rad)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array([
        [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
        [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
        [-st, sf * ct, cf * ct],
    ])


class FlightModel:
    """One JSBSim instance of the quadplane at a fixed physics rate.

    Usage: ``reset(ic, wind, seed)``, then repeatedly ``set_controls(u)``,
    ``run(n)`` and ``state()``. ``trim_controls`` holds the 8 channels that
    keep the initial condition in equilibrium. ``time_s`` counts from 0 at
    the initial condition in exact multiples of the physics step.
    """

    def __init__(self, aircraft_dir: Path | None = None, physics_rate_hz: float = 400.0,
                 airframe: Airframe | None = None) -> None:
        if not (math.isfinite(physics_rate_hz) and 50.0 <= physics_rate_hz <= 5000.0):
            raise ConfigError(f"physics_rate_hz {physics_rate_hz!r} is outside 50..5000 Hz")
        if airframe is not None and not isinstance(airframe, Airframe):
            raise ConfigError(f"airframe must be an Airframe, got {type(airframe).__name__}")
        self.airframe = airframe or Airframe()
        self.aircraft_dir = Path(aircraft_dir).resolve() if aircraft_dir else DEFAULT_AIRCRAFT_DIR
        self.physics_rate_hz = float(physics_rate_hz)
        self.dt = 1.0 / self.physics_rate_hz
        self._fdm = self._load(self.aircraft_dir, self.dt)
        pm = self._fdm.get_property_manager()

        def node(name: str):
            n = pm.get_node(name)
            if n is None:
                raise ModelError(f"{self.aircraft_dir}: the model defines no property {name}")
            return n

        self._controls = [node(p) for p in _CHANNEL_PROPS]
        # The airframe's battery and thrust factors (another aircraft folder
        # is flown as it is, unless varied explicitly); JSBSim's reset puts
        # declared property values back, so _initialize writes them again.
        self._airframe_nodes = [(node(name), value) for name, value in self.airframe.properties().items()] \
            if aircraft_dir is None or not self.airframe.nominal else []
        self._gust_nodes = [node(p) for p in _GUST_PROPS]
        self._vel_nodes = [node(p) for p in ("velocities/v-north-fps", "velocities/v-east-fps",
                                             "velocities/v-down-fps")]
        self._hagl_node = node("position/h-agl-ft")
        self.turbulence: DrydenTurbulence | None = None
        self.gust_ned = (0.0, 0.0, 0.0)
        self._alpha_max = node("aero/stall/alpha0-rad").get_double_value()
        names = [
            "position/lat-geod-deg", "position/long-gc-deg", "position/h-sl-meters",
            "position/h-agl-ft", "velocities/v-north-fps", "velocities/v-east-fps",
            "velocities/v-down-fps", "attitude/phi-rad", "attitude/theta-rad",
            "attitude/psi-rad", "velocities/p-rad_sec", "velocities/q-rad_sec",
            "velocities/r-rad_sec", "forces/fbx-total-lbs", "forces/fby-total-lbs",
            "forces/fbz-total-lbs", "inertia/mass-slugs", "velocities/vtrue-fps",
            "velocities/vc-fps", "aero/alpha-rad", "aero/beta-rad", "atmosphere/P-psf",
            "aero/qbar-psf", "atmosphere/T-R",
            "propulsion/rotor[0]/rpm", "propulsion/rotor[1]/rpm",
            "propulsion/rotor[2]/rpm", "propulsion/rotor[3]/rpm", "propulsion/pusher/rpm",
        ]
        self._state_nodes = [node(n) for n in names]
        # Any contact (skid or structure) touching shows as a gear force.
        self._gear_nodes = [node(f"forces/fb{a}-gear-lbs") for a in "xyz"]
        self._acc_nodes = [node(n) for n in (
            "accelerations/udot-ft_sec2", "accelerations/vdot-ft_sec2", "accelerations/wdot-ft_sec2",
            "accelerations/pdot-rad_sec2", "accelerations/qdot-rad_sec2", "accelerations/rdot-rad_sec2",
        )]
        self._check_nodes = [node(n) for n in (
            "velocities/p-rad_sec", "velocities/q-rad_sec", "velocities/r-rad_sec",
            "velocities/vtrue-fps", "velocities/v-north-fps", "velocities/v-east-fps",
            "velocities/v-down-fps",
        )]
        # Trims are deterministic functions of the IC: solved once, cached
        # (keys: ("ground", heading), ("hover", height, heading),
        # ("cruise", airspeed, height)).
        self._trims: dict[tuple, object] = {}
        self._steps = 0
        self.trim_controls: tuple[float, ...] = channels.SAFE
        self.ic: InitialCondition | None = None
        self.wind = Wind()
        self.seed = 0
        self._ready = False  # reset() puts the model in a state to fly
        # The IC setters branch on which kind of quantity was set last; one
        # throw-away placement makes the first real reset take the same
        # branches as every later one.
        self._place(1.0, 0.0, 0.0, None, Wind())

    # -- loading -------------------------------------------------------------

    @staticmethod
    def _load(aircraft_dir: Path, dt: float):
        import jsbsim  # here, so that importing sil.fdm stays cheap

        xml = aircraft_dir / f"{aircraft_dir.name}.xml"
        if not xml.is_file():
            raise ModelError(f"aircraft model not found: {xml}")
        jsbsim.FGJSBBase().debug_lvl = 0  # no banner, no per-file echo
        try:
            fdm = jsbsim.FGFDMExec(str(aircraft_dir.parent))
            fdm.set_aircraft_path(str(aircraft_dir.parent))
            fdm.set_engine_path(str(aircraft_dir))
            fdm.set_systems_path(str(aircraft_dir))
            # Before loading: filters and actuators discretise with the dt
            # they see at construction (a later set_dt leaves them wrong).
            fdm.set_dt(dt)
            ok = fdm.load_model(aircraft_dir.name)
        except Exception as exc:  # JSBSim raises BaseError subclasses on XML errors
            raise ModelError(f"{xml}: JSBSim failed to load the model: {exc}") from exc
        if not ok:
            raise ModelError(f"{xml}: JSBSim load_model returned False (see JSBSim's messages on stderr)")
        fdm.disable_output()
        return fdm

    # -- initial conditions --------------------------------------------------

    @property
    def time_s(self) -> float:
        """Simulation time since the initial condition, s."""
        return self._steps * self.dt

    @property
    def jsbsim(self):
        """The underlying ``jsbsim.FGFDMExec`` (for tests and diagnostics)."""
        return self._fdm

    def _place(self, height_m: float, heading_rad: float, pitch_rad: float,
               air_body: Sequence[float] | None, wind: Wind, roll_rad: float = 0.0,
               rates: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """Write the JSBSim IC: at home, ``height_m`` CG above ground, moving
        at ``air_body`` relative to the air (body axes, m/s), or at rest
        relative to the ground if ``air_body`` is None; body ``rates`` rad/s."""
        f = self._fdm
        # Start from the same IC state every time: JSBSim's IC setters blend
        # each new value with the previous state (see canonical_ic.xml).
        if not f.load_ic(str(_CANONICAL_IC), False):
            raise ModelError(f"{_CANONICAL_IC}: JSBSim could not load this initial-condition file")
        f["ic/lat-geod-deg"] = HOME_LAT_DEG
        f["ic/long-gc-deg"] = HOME_LON_DEG
        f["ic/terrain-elevation-ft"] = HOME_ELEVATION_M / FT
        f["ic/h-agl-ft"] = height_m / FT
        f["ic/phi-rad"] = roll_rad
        f["ic/theta-rad"] = pitch_rad
        f["ic/psi-true-rad"] = heading_rad
        f["ic/p-rad_sec"] = rates[0]
        f["ic/q-rad_sec"] = rates[1]
        f["ic/r-rad_sec"] = rates[2]
        wind_ned = np.array([wind.north_mps, wind.east_mps, wind.down_mps])
        if air_body is None:
            ground_ned = np.zeros(3)
        else:
            ground_ned = _body_to_ned(roll_rad, pitch_rad, heading_rad) @ np.asarray(air_body) + wind_ned
        f["ic/vn-fps"] = ground_ned[0] / FT
        f["ic/ve-fps"] = ground_ned[1] / FT
        f["ic/vd-fps"] = ground_ned[2] / FT
        # The IC's wind (what the zero-length IC frame flies in) is the
        # true-air vector minus the ground vector; of its setters only the
        # horizontal magnitude and direction are writable, and both keep the
        # ground velocity. A vertical wind reaches the physics only from the
        # first step on (sil.fdm sets the atmosphere's wind after the IC).
        horizontal = math.hypot(wind_ned[0], wind_ned[1])
        if horizontal > 0.0:
            f["ic/vw-mag-fps"] = horizontal / FT
            f["ic/vw-dir-deg"] = math.degrees(math.atan2(wind_ned[1], wind_ned[0]))
        for n in self._gust_nodes:  # still air for trims and evaluations; reset() sets the weather
            n.set_double_value(0.0)

    def _initialize(self, controls: Sequence[float]) -> None:
        """Reset every JSBSim model and run the zero-length IC frame with the
        actuators in trim mode, so every lag starts at its input."""
        f = self._fdm
        f["atmosphere/turb-type"] = 0  # Tustin divides by dt: off during the dt = 0 IC frame
        f.set_trim_status(True)
        try:
            # Re-initialises every model (filter states, turbulence, gear) and
            # resets the declared channel properties to 0 ...
            f.reset_to_initial_conditions(0)
            for n, v in self._airframe_nodes:
                n.set_double_value(v)
            # ... so the IC frame that matters runs again with the controls.
            for n, v in zip(self._controls, controls):
                n.set_double_value(float(v))
            f.run_ic()
        finally:
            f.set_trim_status(False)

    def _accelerations(self) -> np.ndarray:
        a = np.array([n.get_double_value() for n in self._acc_nodes])
        a[:3] *= FT
        return a

    def _evaluate(self, controls: Sequence[float], height_m: float, pitch_rad: float = 0.0,
                  air_body: Sequence[float] | None = None, roll_rad: float = 0.0,
                  rates: Sequence[float] = (0.0, 0.0, 0.0), heading_rad: float = 0.0) -> np.ndarray:
        self._ready = False
        self._place(height_m, heading_rad, pitch_rad, air_body, Wind(), roll_rad, rates)
        self._initialize(controls)
        return self._accelerations()

    def body_accelerations(self, controls: Sequence[float], *, height_m: float = 100.0,
                           air_body_mps: Sequence[float] | None = None,
                           rates_radps: Sequence[float] = (0.0, 0.0, 0.0),
                           roll_rad: float = 0.0, pitch_rad: float = 0.0) -> np.ndarray:
        """The six body accelerations of the aircraft at one instant:
        ``(udot, vdot, wdot)`` m/s^2 and ``(pdot, qdot, rdot)`` rad/s^2.

        Still air, ``height_m`` above home, heading north, attitude
        ``roll_rad``/``pitch_rad``, velocity relative to the air
        ``air_body_mps`` (body axes; None = at rest), body rates
        ``rates_radps``, every rotor and surface settled at ``controls``.
        This is what the trim solves on; use it for control effectiveness
        and numerical linearisation. Call ``reset`` before flying again.
        """
        if len(controls) != channels.N_CHANNELS:
            raise ConfigError(f"body_accelerations needs {channels.N_CHANNELS} channels, got {len(controls)}")
        return self._evaluate(controls, float(height_m), float(pitch_rad), air_body_mps,
                              float(roll_rad), rates_radps)

    def _cruise_trim(self, airspeed: float, height: float) -> trim.CruiseTrim:
        key = ("cruise", airspeed, height)
        if key not in self._trims:
            def accelerations(alpha: float, beta: float, controls: Sequence[float]) -> np.ndarray:
                return self._evaluate(controls, height, alpha, _air_body(airspeed, alpha, beta))

            self._trims[key] = trim.trim_cruise(accelerations, airspeed, self._alpha_max)
        return self._trims[key]  # type: ignore[return-value]

    def cruise_trim(self, airspeed_mps: float, height_m: float = 100.0) -> trim.CruiseTrim:
        """Solve (and cache) the level cruise trim in still air; raises
        ConfigError below the stall speed or beyond the pusher's authority.
        Call ``reset`` before flying again."""
        return self._cruise_trim(float(airspeed_mps), float(height_m))

    def reset(self, ic: InitialCondition, wind: Wind = Wind(), seed: int = 0) -> None:
        """Start a run: equilibrium at ``ic`` in ``wind``; ``seed`` makes the
        turbulence reproducible (its own stream, :func:`sil.seeds.rng_for`).
        Sets ``trim_controls`` and the applied controls to the trim, and
        ``time_s`` to 0."""
        if not isinstance(ic, InitialCondition):
            raise ConfigError(f"reset needs an InitialCondition, got {type(ic).__name__}")
        if not isinstance(wind, Wind):
            raise ConfigError(f"reset needs a Wind, got {type(wind).__name__}")
        check_seed(seed)
        heading = math.radians(ic.heading_deg)
        if ic.kind == "ground":
            controls, pitch, air = channels.SAFE, 0.0, None
            key = ("ground", heading)
            if key not in self._trims:
                self._trims[key] = trim.rest_height(
                    lambda h: float(self._evaluate(controls, h, heading_rad=heading)[2]), 0.01, 1.0)
            height = self._trims[key]
        elif ic.kind == "hover":
            height, pitch, air = ic.height_m, 0.0, None
            key = ("hover", height, heading)
            if key not in self._trims:
                self._trims[key] = trim.trim_hover(
                    lambda u: self._evaluate(u, height, heading_rad=heading))
            controls = self._trims[key]
        else:
            t = self._cruise_trim(float(ic.airspeed_mps), float(ic.height_m))
            height, pitch, controls = ic.height_m, t.alpha_rad, t.controls
            air = _air_body(ic.airspeed_mps, t.alpha_rad, t.beta_rad)
        self._place(height, heading, pitch, air, wind)
        self._initialize(controls)
        self._set_weather(wind, seed)
        self.trim_controls = tuple(float(c) for c in controls)
        self.ic, self.wind, self.seed = ic, wind, seed
        self._steps = 0
        self._ready = True

    def _set_weather(self, wind: Wind, seed: int) -> None:
        f = self._fdm
        # The IC frame leaves round-off wind of order 1e-13 ft/s behind: the
        # exact components again. JSBSim's turbulence stays off (turb-type 0,
        # set by _initialize); ours goes to the gust properties.
        f["atmosphere/wind-north-fps"] = wind.north_mps / FT
        f["atmosphere/wind-east-fps"] = wind.east_mps / FT
        f["atmosphere/wind-down-fps"] = wind.down_mps / FT
        f["simulation/randomseed"] = seed
        self.gust_ned = (0.0, 0.0, 0.0)
        self.turbulence = None if wind.turbulence == "none" else DrydenTurbulence(
            rng_for(seed, "turbulence"), wind.turbulence,
            mean_wind_ned=(wind.north_mps, wind.east_mps, wind.down_mps))

    # -- stepping ------------------------------------------------------------

    def set_controls(self, u: Sequence[float]) -> None:
        """Apply the 8 channels (kernel.channels order and ranges; the model's
        actuators clip out-of-range values). Held until the next call."""
        if len(u) != channels.N_CHANNELS:
            raise ConfigError(f"set_controls needs {channels.N_CHANNELS} channels, got {len(u)}")
        for n, v in zip(self._controls, u):
            n.set_double_value(v)

    def run(self, n_steps: int) -> None:
        """Advance ``n_steps`` physics steps; raises PhysicsDiverged on a
        non-finite or impossible state."""
        if not self._ready:
            raise ConfigError("FlightModel.run() before reset() (or after a trim/evaluation call)")
        run = self._fdm.run
        turb = self.turbulence
        if turb is None:
            for _ in range(n_steps):
                run()
        else:
            # The gust of each physics step from the state at its start: the
            # vehicle's speed through the mean air and its height.
            vn, ve, vd = self._vel_nodes
            hagl = self._hagl_node
            gn, ge, gd = self._gust_nodes
            dt = self.dt
            for _ in range(n_steps):
                g = turb.step_ned(dt, (vn.get_double_value() * FT, ve.get_double_value() * FT,
                                       vd.get_double_value() * FT), hagl.get_double_value() * FT)
                gn.set_double_value(g[0] / FT)
                ge.set_double_value(g[1] / FT)
                gd.set_double_value(g[2] / FT)
                run()
            self.gust_ned = g
        self._steps += n_steps
        p, q, r, vt, vn, ve, vd = (n.get_double_value() for n in self._check_nodes)
        if not (abs(p) <= MAX_BODY_RATE_RADPS and abs(q) <= MAX_BODY_RATE_RADPS
                and abs(r) <= MAX_BODY_RATE_RADPS and vt * FT <= MAX_SPEED_MPS
                and (vn * vn + ve * ve + vd * vd) * FT * FT <= MAX_SPEED_MPS**2):
            raise PhysicsDiverged(
                f"physics diverged at t={self.time_s:.4f} s: p={p:.4g} q={q:.4g} r={r:.4g} rad/s, "
                f"airspeed={vt * FT:.4g} m/s, v_ned=({vn * FT:.4g}, {ve * FT:.4g}, {vd * FT:.4g}) m/s "
                f"(limits {MAX_BODY_RATE_RADPS:g} rad/s, {MAX_SPEED_MPS:g} m/s)"
            )

    def state(self) -> VehicleState:
        """The truth state now."""
        (lat, lon, h_sl, h_agl_ft, vn, ve, vd, phi, theta, psi, p, q, r,
         fx, fy, fz, mass, vt, vc, alpha, beta, p_psf, qbar, t_r,
         rpm0, rpm1, rpm2, rpm3, rpm_p) = (n.get_double_value() for n in self._state_nodes)
        acc = FT / mass  # lbf / slug = ft/s^2
        qw, qx, qy, qz = euler_to_quaternion(phi, theta, psi)
        north, east, down = _HOME_NED(lat, lon, h_sl)
        return VehicleState(
            time_s=self._steps * self.dt,
            lat_deg=lat,
            lon_deg=lon,
            alt_msl_m=h_sl,
            alt_agl_m=h_agl_ft * FT,
            north_m=north,
            east_m=east,
            down_m=down,
            vn=vn * FT,
            ve=ve * FT,
            vd=vd * FT,
            qw=qw, qx=qx, qy=qy, qz=qz,
            roll=phi,
            pitch=theta,
            yaw=math.remainder(psi, 2 * math.pi),
            p=p, q=q, r=r,
            ax=fx * acc,
            ay=fy * acc,
            az=fz * acc,
            airspeed_mps=vt * FT,
            ias_mps=vc * FT,
            alpha_rad=alpha,
            beta_rad=beta,
            static_pressure_pa=p_psf * PSF,
            dynamic_pressure_pa=qbar * PSF,
            temperature_c=t_r / 1.8 - 273.15,
            on_ground=any(n.get_double_value() != 0.0 for n in self._gear_nodes),
            motor_rpm=(rpm0, rpm1, rpm2, rpm3),
            pusher_rpm=rpm_p,
        )

    def property(self, name: str) -> float:
        """Read any JSBSim property (slow path, for tests and logging)."""
        return float(self._fdm[name])
