"""Driver types of the sample traffic: SUMO vehicle-type parameters with a stated reason each.

Each type is one SUMO ``<vType>``. Car following is SUMO's Krauss model (its default); lane
changing is the sublane model ``SL2015`` (used automatically with ``--lateral-resolution``), so
vehicles have a continuous lateral position. The parameters are SUMO's own
(https://sumo.dlr.de/docs/Definition_of_Vehicles%2C_Vehicle_Types%2C_and_Routes.html):

- ``tau`` [s]: desired time headway (the driver's reaction time in Krauss).
- ``accel``, ``decel`` [m/s²]: comfortable acceleration and braking.
- ``sigma`` [-]: driver imperfection in 0..1 (random deceleration).
- ``speed_factor`` [-], ``speed_dev`` [-]: desired speed as a multiple of the speed limit, with
  its per-vehicle spread (SUMO draws ``speedFactor ~ N(speed_factor, speed_dev)``).
- ``min_gap`` [m]: standstill gap to the leader.
- ``lc_assertive``: >1 accepts smaller gaps when changing lanes.
- ``lc_speed_gain``: eagerness to change lanes to go faster.
- ``lc_cooperative``: willingness to make room for others (0..1).
- ``lc_keep_right``: eagerness to return to the right lanes.
- ``lc_sigma`` [m]: lateral positioning imperfection (random lateral drift inside the lane).
- ``lat_alignment``: preferred lateral position in the lane (``center``, ``arbitrary``...).
- ``max_speed_lat`` [m/s]: the largest lateral speed.

Weaving is the one behaviour SUMO's parameters do not give on their own: ``lcSigma`` makes a
slow random drift of a few decimetres, not a sustained side-to-side motion. The weaving type
therefore also carries a :class:`Weave` (amplitude, period, noise): the simulation commands the
weaving vehicles' lateral offset every step through ``vehicle.changeSublane`` so that it follows
``A sin(2 pi t / P + phase)`` plus a smoothed random walk (see :mod:`analysis.simulation.run`).

Four more types carry the behaviours the closed loop's situations need, so that those situations
only place drivers and what the drivers do comes from their type, as it does in any traffic they
appear in: the *tailgater* (SUMO's ``tau`` and ``minGap``), the *cutter* (SUMO's gap acceptance
``lcAssertive``, ``lcPushy`` and ``minGapLat``, plus a brake check after it moves in), the
*brake checker* (speed surging and brake-checking a close follower) and the *lane switcher*
(lane changes back and forth). What SUMO's parameters cannot give is a
:class:`~analysis.simulation.behaviours.Surge`, :class:`~analysis.simulation.behaviours.BrakeCheck`
or :class:`~analysis.simulation.behaviours.LaneSwitch` of the type, commanded for every vehicle of
it by :class:`~analysis.simulation.behaviours.BehaviourController`.

The committed sample traffic keeps the four original types (:data:`DEFAULT_MIX`); the simulated
study draws from :data:`STUDY_MIX`, which holds all eight, so raters see every behaviour the
closed loop tests.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from types import MappingProxyType

from analysis.errors import InputError
from analysis.road import DEFAULT_VEHICLE_LENGTH, DEFAULT_VEHICLE_WIDTH
from analysis.simulation.behaviours import BrakeCheck, LaneSwitch, Surge

__all__ = [
    "DEFAULT_MIX",
    "DRIVER_TYPES",
    "EGO_TYPE",
    "HIGH_RISK_TYPES",
    "STUDY_MIX",
    "DriverType",
    "Weave",
    "parse_mix",
]


@dataclass(frozen=True)
class Weave:
    """Commanded in-lane weaving of one driver type.

    Attributes
    ----------
    amplitude_m : float
        Peak lateral offset from the lane centre [m].
    period_s : tuple of float
        Range (low, high) the per-vehicle weaving period is drawn from, uniformly [s].
    noise_m : float
        Standard deviation of the smoothed random offset added to the sinusoid [m].
    """

    amplitude_m: float
    period_s: tuple[float, float]
    noise_m: float


@dataclass(frozen=True)
class DriverType:
    """One driver type: its SUMO ``<vType>`` parameters and why (see module docstring for units)."""

    name: str
    reason: str
    tau: float
    accel: float
    decel: float
    sigma: float
    speed_factor: float
    speed_dev: float
    min_gap: float
    lc_assertive: float
    lc_speed_gain: float
    lc_cooperative: float
    lc_keep_right: float
    lc_sigma: float
    lat_alignment: str
    max_speed_lat: float
    length: float = DEFAULT_VEHICLE_LENGTH
    width: float = DEFAULT_VEHICLE_WIDTH
    color: str = "0.7,0.7,0.7"
    weave: Weave | None = None
    surge: Surge | None = None
    brake_check: BrakeCheck | None = None
    lane_switch: LaneSwitch | None = None
    #: further SUMO ``<vType>`` attributes as (name, value) pairs, written verbatim
    sumo_extra: tuple[tuple[str, str], ...] = ()

    def vtype_attributes(self) -> dict[str, str]:
        """The ``<vType>`` XML attributes, SUMO's names, fixed formatting (byte-stable files)."""
        return {
            "id": self.name,
            "vClass": "passenger",
            "carFollowModel": "Krauss",
            "laneChangeModel": "SL2015",
            "length": f"{self.length:g}",
            "width": f"{self.width:g}",
            "tau": f"{self.tau:g}",
            "accel": f"{self.accel:g}",
            "decel": f"{self.decel:g}",
            "emergencyDecel": f"{max(9.0, self.decel):g}",
            "sigma": f"{self.sigma:g}",
            "speedFactor": f"normc({self.speed_factor:g},{self.speed_dev:g},0.2,2)",
            "minGap": f"{self.min_gap:g}",
            "lcAssertive": f"{self.lc_assertive:g}",
            "lcSpeedGain": f"{self.lc_speed_gain:g}",
            "lcCooperative": f"{self.lc_cooperative:g}",
            "lcKeepRight": f"{self.lc_keep_right:g}",
            "lcSigma": f"{self.lc_sigma:g}",
            "latAlignment": self.lat_alignment,
            "maxSpeedLat": f"{self.max_speed_lat:g}",
            "color": self.color,
            **dict(self.sumo_extra),
        }

    def as_record(self) -> dict[str, object]:
        """Flat parameters for the ``.types.csv`` file (no ``reason``; weave flattened)."""
        skip = {"reason", "weave", "color", "sumo_extra", "surge", "brake_check", "lane_switch"}
        rec = {k: v for k, v in asdict(self).items() if k not in skip}
        rec["sumo_extra"] = " ".join(f"{k}={v}" for k, v in self.sumo_extra)
        rec["weave_amplitude_m"] = self.weave.amplitude_m if self.weave else 0.0
        rec["weave_period_min_s"] = self.weave.period_s[0] if self.weave else 0.0
        rec["weave_period_max_s"] = self.weave.period_s[1] if self.weave else 0.0
        rec["weave_noise_m"] = self.weave.noise_m if self.weave else 0.0
        return {**rec, **self._behaviour_record()}

    def _behaviour_record(self) -> dict[str, float]:
        """The behaviours' parameters, 0 where the type has none (columns of ``.types.csv``)."""
        s, b, w = self.surge, self.brake_check, self.lane_switch
        return {
            "surge_high_factor": s.high_factor if s else 0.0,
            "surge_low_factor": s.low_factor if s else 0.0,
            "surge_hold_min_s": s.hold_s[0] if s else 0.0,
            "surge_hold_max_s": s.hold_s[1] if s else 0.0,
            "surge_decel": s.decel if s else 0.0,
            "brake_check_headway_s": b.trigger_headway_s if b else 0.0,
            "brake_check_decel": b.decel if b else 0.0,
            "brake_check_drop_mps": b.speed_drop_mps if b else 0.0,
            "brake_check_hold_s": b.hold_s if b else 0.0,
            "brake_check_rate_per_min": b.rate_per_min if b else 0.0,
            "lane_switch_period_min_s": w.period_s[0] if w else 0.0,
            "lane_switch_period_max_s": w.period_s[1] if w else 0.0,
        }


#: The four driver types of the sample traffic, by name.
DRIVER_TYPES: Mapping[str, DriverType] = MappingProxyType(
    {
        t.name: t
        for t in (
            DriverType(
                name="aggressive",
                reason=(
                    "short headway and small standstill gap (tailgating), desired speed 25 % over "
                    "the limit, brisk acceleration and hard braking, eager and assertive lane "
                    "changes that accept small gaps, look ahead for a faster lane, overtake on "
                    "the right and yield little; little dawdling"
                ),
                tau=0.6,
                accel=3.5,
                decel=6.0,
                sigma=0.2,
                speed_factor=1.25,
                speed_dev=0.05,
                min_gap=1.0,
                lc_assertive=3.0,
                lc_speed_gain=5.0,
                lc_cooperative=0.1,
                lc_keep_right=0.0,
                lc_sigma=0.1,
                lat_alignment="center",
                max_speed_lat=1.5,
                color="1,0.2,0.2",
                # looks 5 s ahead for a faster lane and overtakes on the right too: without these
                # SL2015 leaves aggressive drivers stuck behind slower cars at moderate density
                sumo_extra=(("lcSpeedGainLookahead", "5"), ("lcOvertakeRight", "1")),
            ),
            DriverType(
                name="careful",
                reason=(
                    "SUMO's defaults for a passenger car: 1 s headway, the speed limit, centred "
                    "in the lane, ordinary lane changing"
                ),
                tau=1.0,
                accel=2.6,
                decel=4.5,
                sigma=0.3,
                speed_factor=1.0,
                speed_dev=0.05,
                min_gap=2.5,
                lc_assertive=1.0,
                lc_speed_gain=1.0,
                lc_cooperative=1.0,
                lc_keep_right=1.0,
                lc_sigma=0.0,
                lat_alignment="center",
                max_speed_lat=1.0,
                color="0.2,0.6,1",
            ),
            DriverType(
                name="timid",
                reason=(
                    "long headway and large gap, desired speed 25 % under the limit, gentle "
                    "acceleration and braking, reluctant lane changes that need large gaps, "
                    "cooperative, keeps right"
                ),
                tau=2.0,
                accel=1.5,
                decel=3.0,
                sigma=0.2,
                speed_factor=0.75,
                speed_dev=0.05,
                min_gap=4.0,
                lc_assertive=0.5,
                lc_speed_gain=0.1,
                lc_cooperative=1.0,
                lc_keep_right=2.0,
                lc_sigma=0.0,
                lat_alignment="center",
                max_speed_lat=0.6,
                color="0.3,0.8,0.3",
            ),
            DriverType(
                name="weaving",
                reason=(
                    "an inattentive driver who drifts side to side inside the lane: lateral "
                    "imperfection (lcSigma) and arbitrary lateral alignment in SUMO, plus a "
                    "commanded sinusoidal weave of about 0.7 m with a period of 3-6 s and "
                    "random noise; otherwise an ordinary driver (speed limit, 1.2 s headway)"
                ),
                tau=1.2,
                accel=2.6,
                decel=4.5,
                sigma=0.5,
                speed_factor=1.0,
                speed_dev=0.05,
                min_gap=2.5,
                lc_assertive=1.0,
                lc_speed_gain=1.0,
                lc_cooperative=0.5,
                lc_keep_right=0.5,
                lc_sigma=0.5,
                lat_alignment="arbitrary",
                max_speed_lat=1.5,
                color="1,0.8,0",
                weave=Weave(amplitude_m=0.7, period_s=(3.0, 6.0), noise_m=0.15),
            ),
            DriverType(
                name="tailgater",
                reason=(
                    "follows at a 0.3 s headway with a 0.5 m standstill gap and wants 15 % over "
                    "the limit, so it closes up on whoever is ahead of it and stays there: it "
                    "never changes lanes to go faster nor to keep right (it pushes instead), "
                    "little cooperation"
                ),
                tau=0.3,
                accel=3.0,
                decel=6.0,
                sigma=0.2,
                speed_factor=1.15,
                speed_dev=0.05,
                min_gap=0.5,
                lc_assertive=1.5,
                lc_speed_gain=0.0,
                lc_cooperative=0.2,
                lc_keep_right=0.0,
                lc_sigma=0.0,
                lat_alignment="center",
                max_speed_lat=1.0,
                color="0.9,0.3,0.6",
            ),
            DriverType(
                name="cutter",
                reason=(
                    "cuts in at small gaps: very assertive (lcAssertive 10 accepts a tenth of "
                    "the usual gap), pushy sideways (lcPushy 1, 0.3 m lateral gap), no "
                    "cooperation, eager for speed (20 % over the limit, looks 5 s ahead, "
                    "overtakes on the right), and brakes (5 m/s², 5 m/s off for 2 s) when the "
                    "car behind is within 1 s, as it is right after a cut-in"
                ),
                tau=0.6,
                accel=3.5,
                decel=6.0,
                sigma=0.2,
                speed_factor=1.2,
                speed_dev=0.05,
                min_gap=1.0,
                lc_assertive=10.0,
                lc_speed_gain=10.0,
                lc_cooperative=0.0,
                lc_keep_right=0.0,
                lc_sigma=0.0,
                lat_alignment="center",
                max_speed_lat=2.0,
                color="0.8,0.1,0.1",
                brake_check=BrakeCheck(
                    trigger_headway_s=1.0,
                    decel=5.0,
                    speed_drop_mps=5.0,
                    hold_s=2.0,
                    rate_per_min=30.0,
                    cooldown_s=10.0,
                ),  # fmt: skip
                sumo_extra=(
                    ("lcSpeedGainLookahead", "5"),
                    ("lcOvertakeRight", "1"),
                    ("lcPushy", "1"),
                    ("minGapLat", "0.3"),
                ),
            ),
            DriverType(
                name="brake_checker",
                reason=(
                    "surges and slows for no reason (its desired speed alternates between "
                    "120 % and 80 % of its own every 3-6 s) and brake-checks: with a follower "
                    "within 1.2 s it brakes at 6 m/s² by 8 m/s and holds that for 1.5 s, at "
                    "most every 8 s; a short headway otherwise"
                ),
                tau=0.8,
                accel=3.5,
                decel=6.0,
                sigma=0.4,
                speed_factor=1.05,
                speed_dev=0.05,
                min_gap=1.5,
                lc_assertive=1.5,
                lc_speed_gain=1.0,
                lc_cooperative=0.3,
                lc_keep_right=0.5,
                lc_sigma=0.0,
                lat_alignment="center",
                max_speed_lat=1.0,
                color="0.7,0.2,0.9",
                surge=Surge(high_factor=1.2, low_factor=0.8, hold_s=(3.0, 6.0)),
                brake_check=BrakeCheck(
                    trigger_headway_s=1.2,
                    decel=6.0,
                    speed_drop_mps=8.0,
                    hold_s=1.5,
                    rate_per_min=12.0,
                    cooldown_s=8.0,
                ),  # fmt: skip
            ),
            DriverType(
                name="lane_switcher",
                reason=(
                    "switches lanes back and forth: asks for a lane change to a neighbouring "
                    "lane every 3-5 s (SUMO carries it out when its safety rules allow), "
                    "assertive enough (lcAssertive 2) to take moderate gaps, little "
                    "cooperation; a little under the limit, so others keep meeting it"
                ),
                tau=1.0,
                accel=2.6,
                decel=4.5,
                sigma=0.4,
                speed_factor=0.9,
                speed_dev=0.05,
                min_gap=2.0,
                lc_assertive=2.0,
                lc_speed_gain=2.0,
                lc_cooperative=0.3,
                lc_keep_right=0.0,
                lc_sigma=0.2,
                lat_alignment="center",
                max_speed_lat=1.5,
                color="1,0.5,0",
                lane_switch=LaneSwitch(period_s=(3.0, 5.0)),
            ),
        )
    }
)

#: A vehicle type for an externally driven ego vehicle (navigation): no imperfection, no
#: autonomous lane changes worth speaking of; the controller sets speed and lane.
EGO_TYPE = DriverType(
    name="ego",
    reason="externally controlled vehicle (closed-loop navigation)",
    tau=1.0,
    accel=2.6,
    decel=4.5,
    sigma=0.0,
    speed_factor=1.0,
    speed_dev=0.0,
    min_gap=2.5,
    lc_assertive=1.0,
    lc_speed_gain=0.0,
    lc_cooperative=1.0,
    lc_keep_right=0.0,
    lc_sigma=0.0,
    lat_alignment="center",
    max_speed_lat=1.0,
    color="1,0,0",
)

#: The types whose drivers are risky to their neighbours (the ground truth of the closed loop's
#: exposure metric and of the identification AUC; no model ever reads it).
HIGH_RISK_TYPES: frozenset[str] = frozenset(
    {"aggressive", "weaving", "tailgater", "cutter", "brake_checker", "lane_switcher"}
)

#: Share of each type in the default traffic mix (``--mix``), the committed sample's.
DEFAULT_MIX: Mapping[str, float] = MappingProxyType(
    {"aggressive": 0.15, "careful": 0.55, "timid": 0.15, "weaving": 0.15}
)

#: The simulated study's mix: every type, so raters see every behaviour the closed loop tests;
#: a third of the drivers are of a high-risk type, as in the default mix.
STUDY_MIX: Mapping[str, float] = MappingProxyType(
    {
        "aggressive": 0.06,
        "careful": 0.5,
        "timid": 0.15,
        "weaving": 0.06,
        "tailgater": 0.06,
        "cutter": 0.06,
        "brake_checker": 0.06,
        "lane_switcher": 0.05,
    }
)


def parse_mix(text: str | Mapping[str, float]) -> dict[str, float]:
    """Parse ``"aggressive=0.15,careful=0.55,..."`` into shares that sum to 1.

    Types left out get share 0. Shares are normalised, so ``aggressive=1,careful=3`` is 25/75.

    Raises
    ------
    InputError
        Naming the offending item: an unknown type, a non-number, a negative share, or all zero.
    """
    if isinstance(text, Mapping):
        items = [(str(k), v) for k, v in text.items()]
    else:
        items = []
        for part in (p.strip() for p in text.split(",")):
            if not part:
                continue
            name, sep, value = part.partition("=")
            if not sep:
                raise InputError(f"mix item {part!r} must look like TYPE=SHARE")
            try:
                share = float(value)
            except ValueError:
                raise InputError(f"mix item {part!r}: share {value!r} is not a number") from None
            items.append((name.strip(), share))
    mix = dict.fromkeys(DRIVER_TYPES, 0.0)
    for name, share in items:
        if name not in DRIVER_TYPES:
            raise InputError(
                f"mix: unknown driver type {name!r}; expected one of {list(DRIVER_TYPES)}"
            )
        if not (share >= 0.0) or share == float("inf"):
            raise InputError(f"mix: share of {name!r} must be a finite number >= 0; got {share}")
        mix[name] = float(share)
    total = sum(mix.values())
    if total <= 0.0:
        raise InputError("mix: at least one share must be > 0")
    return {k: v / total for k, v in mix.items()}
